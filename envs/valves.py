"""The ten valve bodies T0..T9 of the D'Claw lifelong benchmark, as MJCF fragments.

Each valve is described in its own body frame: the hinge axis is +z through the origin and the valve's
top face lies at z = 0. Sizes follow the benchmark's bounding boxes; each valve's top sits its own
clearance above a fully stretched fingertip, measured in the benchmark: 27 mm (T0-T2), 25 mm (T3/T4) and
37 mm (T5-T9). Orientation at angle 0 (world frame, fingers at 60/180/300 degrees) is the benchmark's
too: T3's prongs point at 0/120/240 degrees, between the fingers; the lever of T1/T2 and the corners of
T5/T6/T8 sit 30 degrees off the fingers; T7's pentagon points a corner at -y.

Collision shapes (``valve_collision``):
- ``"hull"`` (default, version 1): the benchmark's. Its valves are meshes and MuJoCo collides a mesh as
  its convex hull, so T1's lever knob acts as the hull of knob and lever (its top layer filled), T5's
  hexagram as a hexagon and T9's star as a pentagon. Here each such valve is one mesh of all its
  pieces' vertices, which MuJoCo collides as the same hull. T3/T4 are capsules in both (as there).
- ``"exact"``: the concave outlines, each a union of convex pieces in the one valve body (geoms of the
  same body never collide with each other). Rays and fingers then find the notches of the star.
Convex valves (T0, T2, T6, T7, T8) are the same in both modes.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

NUM_VALVES = 10
VALVE_COLLISIONS = ("hull", "exact")

# Finger geoms have contype 1 / conaffinity 1 and valve geoms contype 0 / conaffinity 1: fingers collide
# with the valve and with each other (as in the benchmark), never with the mount or the table.
VALVE_COLLISION = 'contype="0" conaffinity="1"'


@dataclass
class ValveSpec:
    """One valve: the MJCF of its geoms (in the valve frame), any mesh assets, and what it is."""

    index: int
    name: str
    description: str
    height: float  # thickness below the top face, m
    top_clearance: float  # m from a fully stretched fingertip up to the top face (the benchmark's)
    offset: tuple[float, float] = (0.0, 0.0)  # m, the shape's centre off the hinge axis (the benchmark's)
    geoms: list[str] = field(default_factory=list)
    meshes: list[str] = field(default_factory=list)


def _fmt(values) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _polygon(radius: float, sides: int, first_angle: float) -> list[tuple[float, float]]:
    """Vertices of a regular polygon with the given circumradius, counter-clockwise."""
    return [
        (radius * math.cos(first_angle + 2 * math.pi * k / sides),
         radius * math.sin(first_angle + 2 * math.pi * k / sides))
        for k in range(sides)
    ]


def _prism_mesh(name: str, outline: list[tuple[float, float]], height: float) -> str:
    """A convex prism mesh asset: the outline extruded from z = -height to z = 0."""
    vertices = [(x, y, z) for z in (0.0, -height) for x, y in outline]
    return f'<mesh name="{name}" vertex="{_fmt(c for v in vertices for c in v)}"/>'


def _mesh_geom(name: str, mesh: str, rgba: str) -> str:
    return f'<geom name="{name}" type="mesh" mesh="{mesh}" rgba="{rgba}" {VALVE_COLLISION}/>'


def _prism_valve(index: int, name: str, description: str, pieces: list[list[tuple[float, float]]],
                 height: float, rgba: str, hull: bool) -> ValveSpec:
    """A valve extruded from convex outlines: one mesh per piece, or (``hull``) one mesh of them all."""
    spec = ValveSpec(index, name, description, height, CLEARANCE_TALL)
    if hull:
        pieces = [[point for outline in pieces for point in outline]]
    for k, outline in enumerate(pieces):
        mesh = f"valve{index}_piece{k}"
        spec.meshes.append(_prism_mesh(mesh, outline, height))
        spec.geoms.append(_mesh_geom(f"valve_piece{k}", mesh, rgba))
    return spec


def _circle(radius: float, segments: int = 48) -> list[tuple[float, float]]:
    return _polygon(radius, segments, 0.0)


def _hub() -> str:
    """T3/T4's central cylinder (r 20 mm, 55 mm long) from the prongs' axis (21 mm below the top) down."""
    return (f'<geom name="valve_hub" type="cylinder" size="0.02 0.0275" pos="0 0 -0.0485" '
            f'rgba="0.5 0.5 0.5 1" {VALVE_COLLISION}/>')


def _star_kites(outer: float, inner: float, points: int, first_angle: float) -> list[list[tuple[float, float]]]:
    """A star polygon cut into convex kites (centre, inner vertex, tip, next inner vertex)."""
    kites = []
    step = 2 * math.pi / points
    for k in range(points):
        tip = first_angle + k * step
        a, b = tip - step / 2, tip + step / 2
        kites.append([
            (0.0, 0.0),
            (inner * math.cos(a), inner * math.sin(a)),
            (outer * math.cos(tip), outer * math.sin(tip)),
            (inner * math.cos(b), inner * math.sin(b)),
        ])
    return kites


# Top-face clearance above a fully stretched fingertip, measured in the benchmark's MJCF.
CLEARANCE_KNOBS, CLEARANCE_PRONGS, CLEARANCE_TALL = 0.027, 0.025, 0.037


def check_valve_collision(valve_collision) -> str:
    if valve_collision not in VALVE_COLLISIONS:
        raise ValueError(f"valve_collision must be one of {VALVE_COLLISIONS}, got {valve_collision!r}")
    return valve_collision


# The benchmark's valve meshes sit a few millimetres off the hinge axis: the centre of each shape's
# collision hull, (x, y) in m at angle 0, measured from the support function of its mesh's hull.
# T3/T4 are primitives centred on the axis.
HINGE_OFFSETS = {0: (-0.0003, -0.0002), 1: (-0.00165, -0.0007), 2: (-0.00345, 0.0013), 5: (0.0036, 0.0032),
                 6: (0.0014, 0.0019), 7: (0.0, 0.003), 8: (-0.0003, 0.0001), 9: (0.0009, 0.0023)}


def valve_spec(index: int, valve_collision: str = "hull") -> ValveSpec:
    """The MJCF description of valve ``index`` (0..9) with "hull" (benchmark) or "exact" collision shapes."""
    if not isinstance(index, numbers.Integral) or isinstance(index, bool) or not 0 <= index < NUM_VALVES:
        raise ValueError(f"valve must be an int in 0..{NUM_VALVES - 1}, got {index!r}")
    hull = check_valve_collision(valve_collision) == "hull"
    index = int(index)  # numpy integers too
    spec = _valve_shape(index, hull)
    spec.offset = HINGE_OFFSETS.get(index, (0.0, 0.0))
    return spec


def _valve_shape(index: int, hull: bool) -> ValveSpec:
    up = math.pi / 2  # outlines put a vertex on +y
    if index == 0:
        spec = ValveSpec(0, "square knob", "box 91 x 91 x 27 mm", 0.027, CLEARANCE_KNOBS)
        spec.geoms.append(f'<geom name="valve_knob" type="box" size="0.0455 0.0455 0.0135" pos="0 0 -0.0135" '
                          f'rgba="0.85 0.55 0.2 1" {VALVE_COLLISION}/>')
        return spec
    if index == 1:
        # A round knob (91 mm across, 27 mm thick) with a lever (181 x 24 x 27 mm) on top: 91 x 181 x 54 mm.
        spec = ValveSpec(1, "knob with lever", "knob r 45.5 mm + lever 181 mm, 54 mm tall", 0.054,
                         CLEARANCE_KNOBS)
        if hull:
            # The benchmark's lever knob collides as about a stadium: the hull of two discs (r 45.3 mm)
            # whose centres sit 45 mm either side along the lever (fitted to its mesh's hull within 2 mm).
            outline = [(x, y + side) for side in (-0.045, 0.045) for x, y in _circle(0.0453)]
            spec.meshes.append(_prism_mesh("valve1_hull", outline, 0.054))
            spec.geoms.append(_mesh_geom("valve_hull", "valve1_hull", "0.8 0.25 0.25 1"))
            return spec
        spec.geoms.append(f'<geom name="valve_lever" type="box" size="0.012 0.0905 0.0135" pos="0 0 -0.0135" '
                          f'rgba="0.8 0.25 0.25 1" {VALVE_COLLISION}/>')
        spec.geoms.append(f'<geom name="valve_knob" type="cylinder" size="0.0455 0.0135" pos="0 0 -0.0405" '
                          f'rgba="0.6 0.6 0.65 1" {VALVE_COLLISION}/>')
        return spec
    if index == 2:
        spec = ValveSpec(2, "bar", "box 39 x 181 x 54 mm", 0.054, CLEARANCE_KNOBS)
        spec.geoms.append(f'<geom name="valve_bar" type="box" size="0.0195 0.0905 0.027" pos="0 0 -0.027" '
                          f'rgba="0.25 0.55 0.85 1" {VALVE_COLLISION}/>')
        return spec
    if index == 3:
        # ROBEL's three-prong valve: horizontal capsules (r 21 mm, half-length 35 mm) centred 38 mm out,
        # pointing at 0/120/240 degrees (between the fingers), on a hub (r 20 mm) that reaches up to
        # the prongs' axis.
        spec = ValveSpec(3, "three prongs", "3 capsules r 21 mm at 120 deg + hub r 20 mm", 0.076,
                         CLEARANCE_PRONGS)
        spec.geoms.append(_hub())
        for k in range(3):
            ang = 2 * math.pi * k / 3
            c, s = math.cos(ang), math.sin(ang)
            fromto = _fmt([(0.038 - 0.035) * c, (0.038 - 0.035) * s, -0.021,
                           (0.038 + 0.035) * c, (0.038 + 0.035) * s, -0.021])
            spec.geoms.append(f'<geom name="valve_prong{k}" type="capsule" size="0.021" fromto="{fromto}" '
                              f'rgba="0.3 0.75 0.35 1" {VALVE_COLLISION}/>')
        return spec
    if index == 4:
        spec = ValveSpec(4, "cross", "2 crossing capsules r 21 mm, half-length 74 mm + hub", 0.076,
                         CLEARANCE_PRONGS)
        spec.geoms.append(_hub())
        for k, (x, y) in enumerate([(0.074, 0.0), (0.0, 0.074)]):
            spec.geoms.append(f'<geom name="valve_arm{k}" type="capsule" size="0.021" '
                              f'fromto="{_fmt([-x, -y, -0.021, x, y, -0.021])}" '
                              f'rgba="0.65 0.35 0.8 1" {VALVE_COLLISION}/>')
        return spec
    if index == 5:
        # Hexagram 93 x 106 mm (outer radius 53 mm): the union of two convex equilateral triangles.
        tri_up = _polygon(0.053, 3, up)
        tri_down = _polygon(0.053, 3, -up)
        return _prism_valve(5, "hexagram", "two triangles, outer r 53 mm, 73 mm tall",
                            [tri_up, tri_down], 0.073, "0.9 0.75 0.2 1", hull)
    if index == 6:
        # Equilateral triangle, side 117 mm (circumradius 67.5 mm), 117 x 101 mm.
        return _prism_valve(6, "triangle", "side 117 mm, 73 mm tall",
                            [_polygon(0.117 / math.sqrt(3), 3, up)], 0.073, "0.2 0.7 0.7 1", hull)
    if index == 7:
        # Regular pentagon, circumradius 63 mm: 120 x 114 mm, a corner pointing at -y (as the benchmark's).
        return _prism_valve(7, "pentagon", "circumradius 63 mm, 73 mm tall",
                            [_polygon(0.063, 5, -up)], 0.073, "0.85 0.4 0.6 1", hull)
    if index == 8:
        # Regular hexagon, circumradius 60 mm: 120 x 104 mm.
        return _prism_valve(8, "hexagon", "circumradius 60 mm, 73 mm tall",
                            [_polygon(0.060, 6, up)], 0.073, "0.45 0.65 0.25 1", hull)
    # index == 9: five-pointed star, outer radius 57.8 mm (110 x 105 mm), regular inner radius ratio.
    outer = 0.0578
    inner = outer * math.cos(2 * math.pi / 5) / math.cos(math.pi / 5)
    return _prism_valve(9, "star", "5 points, outer r 57.8 mm, 5 convex kites, 73 mm tall",
                        _star_kites(outer, inner, 5, up), 0.073, "0.95 0.55 0.15 1", hull)
