"""MJCF of the D'Claw valve-turning scene: a three-finger, nine-joint claw above a hinged valve.

Kinematic numbers come from ROBEL's D'Claw and the ten-valve benchmark built on it (docs/environments.md):
finger bases on a 60 mm circle, 120 degrees apart, under a mount 0.335 m up; per finger an abduction joint
14 mm below the base, then two flexion joints 67.5 mm and 68 mm further down, and a fingertip capsule
(r 11 mm, half-length 20 mm) ending 84 mm past the last joint (the fingertip site, 76 mm past it, sits
inside the capsule as in ROBEL). Joints have damping 0.1 and armature 0.001 and the benchmark's hard limits
(j0 -0.45..1.35, j1/j2 +-2 rad); position actuators (kp 10, no force cap) command the narrower ranges.

Finger placement follows the benchmark (version 1): FF at 60 degrees, MF at 300 and TH at 180, i.e.
qpos blocks 0, 1, 2 run clockwise seen from above. Finger frames: local +x points radially outward, +y
along the counter-clockwise tangent, so a positive abduction (joint 0) swings the fingertip
counter-clockwise (it turns the valve towards positive angles) and positive flexion (joints 1, 2) curls
the fingertip inwards, as the benchmark's joints do. The reset pose (0, -pi/3, pi/3) holds the fingertips
open, outside the valve.

Contact and solver follow the benchmark too: elliptic friction cones, condim 4, a 0.5 mm contact margin,
MuJoCo's default contact softness, 50 Newton iterations, and finger geoms that collide with each other as
well as with the valve.
"""
from __future__ import annotations

import math

from drwkv_envs.valves import valve_spec

TIMESTEP = 0.0025  # s, the simulation step of the notes
MOUNT_HEIGHT = 0.335  # finger bases, m above the table
BASE_RADIUS = 0.06
LINK_OFFSETS = (0.014, 0.0675, 0.068)  # base->joint0, joint0->joint1, joint1->joint2
TIP_LENGTH = 0.076  # joint2 -> the fingertip site
TIP_REACH = 0.084  # joint2 -> the end of the fingertip capsule
TIP_RADIUS, TIP_HALF_LENGTH = 0.011, 0.02
# Lowest point of a fully stretched finger (all joints 0); each valve's top sits its own clearance above it.
STRETCHED_TIP = MOUNT_HEIGHT - sum(LINK_OFFSETS) - TIP_REACH
# FF, MF, TH: the benchmark's placement, clockwise from above (qpos blocks 0, 1, 2).
FINGER_ANGLES = (math.radians(60.0), math.radians(300.0), math.radians(180.0))
FINGER_NAMES = ("FF", "MF", "TH")
JOINT_RANGES = ((-0.48, 0.48), (-math.pi / 3, math.pi / 3), (-math.pi / 2, math.pi / 2))  # commanded
JOINT_LIMITS = ((-0.45, 1.35), (-2.0, 2.0), (-2.0, 2.0))  # hard limits of the joints themselves
RESET_POSE = (0.0, -math.pi / 3, math.pi / 3)
KP = 10.0
FRICTION = "0.2 0.005 0.0001"
CONTACT_MARGIN = 0.0005  # m
SOLVER_ITERATIONS = 50
VALVE_DENSITY = 1000.0  # kg/m^3


def valve_top(valve: int) -> float:
    """Height of valve ``valve``'s top face above the table, m."""
    return STRETCHED_TIP + valve_spec(valve).top_clearance

_FINGER_RGBA = "0.15 0.15 0.17 1"
_BRACKET_RGBA = "0.75 0.75 0.78 1"
_TIP_RGBA = "0.95 0.95 0.95 1"


def _finger(k: int) -> str:
    phi = FINGER_ANGLES[k]
    x, y = BASE_RADIUS * math.cos(phi), BASE_RADIUS * math.sin(phi)
    o0, o1, o2 = LINK_OFFSETS
    (lo0, hi0), (lo1, hi1), (lo2, hi2) = JOINT_LIMITS
    tip_centre = TIP_REACH - TIP_RADIUS - TIP_HALF_LENGTH
    return f"""
    <body name="finger{k}" pos="{x:.6g} {y:.6g} {MOUNT_HEIGHT}" euler="0 0 {phi:.6g}">
      <geom class="visual" type="box" size="0.017 0.023 0.007" pos="0 0 -0.004" rgba="{_BRACKET_RGBA}"/>
      <body name="finger{k}_link0" pos="0 0 {-o0}">
        <joint name="f{k}_j0" axis="1 0 0" range="{lo0:.12g} {hi0:.12g}"/>
        <inertial pos="0 0 -0.034" mass="0.085" diaginertia="4e-5 4e-5 1.5e-5"/>
        <geom class="visual" type="box" size="0.0143 0.017 0.0233" pos="0 0 -0.03" rgba="{_FINGER_RGBA}"/>
        <geom class="visual" type="box" size="0.018 0.004 0.012" pos="0 0 -0.062" rgba="{_BRACKET_RGBA}"/>
        <body name="finger{k}_link1" pos="0 0 {-o1}">
          <joint name="f{k}_j1" axis="0 1 0" range="{lo1:.12g} {hi1:.12g}"/>
          <inertial pos="0 0 -0.034" mass="0.085" diaginertia="4e-5 4e-5 1.5e-5"/>
          <geom class="visual" type="box" size="0.017 0.0143 0.0233" pos="0 0 -0.03" rgba="{_FINGER_RGBA}"/>
          <geom class="finger" type="capsule" size="0.013" fromto="0 0 -0.012 0 0 -0.052"/>
          <body name="finger{k}_link2" pos="0 0 {-o2}">
            <joint name="f{k}_j2" axis="0 1 0" range="{lo2:.12g} {hi2:.12g}"/>
            <inertial pos="0 0 -0.035" mass="0.05" diaginertia="2e-5 2e-5 5e-6"/>
            <geom class="visual" type="box" size="0.012 0.0143 0.012" pos="0 0 -0.006" rgba="{_BRACKET_RGBA}"/>
            <geom class="finger" name="f{k}_tip" type="capsule" size="{TIP_RADIUS} {TIP_HALF_LENGTH}"
                  pos="0 0 {-tip_centre:.6g}" rgba="{_TIP_RGBA}"/>
            <site name="f{k}_tip" pos="0 0 {-TIP_LENGTH}" size="0.003" rgba="1 0.2 0.2 0"/>
          </body>
        </body>
      </body>
    </body>"""


def build_mjcf(valve: int, valve_collision: str = "hull") -> str:
    """The scene's MJCF text for valve ``valve`` (0..9); ``valve_collision`` is "hull" or "exact"."""
    spec = valve_spec(valve, valve_collision)
    top = STRETCHED_TIP + spec.top_clearance
    post_top = top - spec.height
    fingers = "".join(_finger(k) for k in range(3))
    actuators = "\n".join(
        f'    <position name="a_f{k}_j{j}" joint="f{k}_j{j}" kp="{KP}" '
        f'ctrlrange="{JOINT_RANGES[j][0]:.12g} {JOINT_RANGES[j][1]:.12g}"/>'
        for k in range(3) for j in range(3)
    )
    meshes = "\n    ".join(spec.meshes)
    geoms = "\n        ".join(spec.geoms)
    return f"""<mujoco model="dclaw_turn_T{valve}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" solver="Newton" cone="elliptic" iterations="{SOLVER_ITERATIONS}"/>
  <size memory="2M"/>
  <visual>
    <global offwidth="1280" offheight="1280"/>
    <quality shadowsize="2048"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <default>
    <joint damping="0.1" armature="0.001"/>
    <!-- MuJoCo's default contact softness (solref 0.02 1), as the benchmark; v0 used stiffer 0.005 1. -->
    <geom friction="{FRICTION}" condim="4" margin="{CONTACT_MARGIN}"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" density="0"/>
    </default>
    <default class="finger">
      <geom contype="1" conaffinity="1" density="0" rgba="0.3 0.3 0.33 1"/>
    </default>
    <default class="valve">
      <geom density="{VALVE_DENSITY:g}"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.72 0.74 0.77"
             width="256" height="256"/>
    <material name="table" texture="grid" texrepeat="16 16"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.65 0.8" rgb2="0.95 0.95 0.97"
             width="64" height="64"/>
    {meshes}
  </asset>
  <worldbody>
    <light pos="0.3 -0.4 0.9" dir="-0.3 0.4 -0.9" diffuse="0.6 0.6 0.6" castshadow="true"/>
    <camera name="main" pos="0 -0.3 0.45" xyaxes="1 0 0 0 0.7296 0.684" fovy="50"/>
    <camera name="side" pos="0 -0.5 0.4" xyaxes="1 0 0 0 0.44 0.898" fovy="45"/>
    <camera name="top" pos="0 0 0.75" xyaxes="1 0 0 0 1 0" fovy="30"/>
    <geom class="visual" name="table" type="plane" size="1 1 0.01" material="table"/>
    <geom class="visual" name="valve_base" type="cylinder" size="0.05 0.006" pos="0 0 0.006" rgba="0.3 0.3 0.3 1"/>
    <geom class="visual" name="valve_post" type="cylinder" size="0.012 {post_top / 2:.6g}"
          pos="0 0 {post_top / 2:.6g}" rgba="0.5 0.5 0.5 1"/>
    <geom class="visual" name="mount" type="cylinder" size="0.1 0.006" pos="0 0 {MOUNT_HEIGHT + 0.006}"
          rgba="0.55 0.55 0.6 0.6"/>
    <site name="target_mark" pos="0.03 0 {top + 0.004:.6g}" size="0.006" rgba="0.1 0.9 0.2 1"/>
    <!-- Fingers first: their nine joints are qpos/qvel 0..8 and the valve hinge is entry 9. -->{fingers}
    <body name="valve" pos="0 0 {top:.6g}" childclass="valve">
      <joint name="valve_hinge" type="hinge" axis="0 0 1" damping="0.1"/>
      <frame pos="{spec.offset[0]:.6g} {spec.offset[1]:.6g} 0">
        {geoms}
      </frame>
      <site name="valve_mark" pos="0.03 0 0.001" size="0.008" rgba="0.9 0.1 0.1 1"/>
    </body>
  </worldbody>
  <actuator>
{actuators}
  </actuator>
</mujoco>
"""
