"""Measure the ten-valve benchmark's valve turns under a fixed open-loop gait, side by side with ours.

The benchmark (fanyangcmu/RL_LL_DClaw_Benchmark, on ROBEL and robel-scenes) runs on mujoco-py; this
script loads its own MJCF files under the current ``mujoco`` bindings and drives them through ROBEL's
action pipeline, re-implemented here from ROBEL's RobotComponent (no benchmark code is imported):

1. the action in [-1, 1]^9 is clipped and mapped linearly onto the commanded ranges
   (j0 +-0.48, j1 +-pi/3, j2 +-pi/2),
2. clipped to those ranges,
3. then moved to at most pi rad/s x 0.1 s from the *current* joint position,
4. written to ``ctrl`` and simulated for 40 steps of 2.5 ms.

Reset: ``mj_resetData``, finger joints at (0, -pi/3, pi/3) each, valve at the start angle, ``mj_forward``.

Two changes are needed to load and run it under current mujoco, and both are recorded in the fixture:
- the robel-scenes files put an ``<?xml ...?>`` declaration after their licence comment, which the
  current XML parser rejects: declarations are removed (in a temporary copy);
- the valve stations' motor hull (``motor_hull``, class ``station_phy_metal``) collides with the valve:
  under mujoco 4 the T5-T9 valves rest inside its 0.5 mm contact margin and friction locks them, while
  the benchmark's datasets show them turning; its contacts are switched off (contype = conaffinity = 0).

Measured: for every valve, the valve's turn (rad) after one and after two cycles of
``drwkv_envs.scripted.gait_action`` (8 steps per cycle), from the Fixed start (angle 0) and from a ring of
start angles. The result is the committed fixture ``tests/fixtures/dclaw_benchmark_turns.json``, which
``tests/envs/test_dclaw_benchmark.py`` checks our v1 against (no network, no benchmark files).

    python bench/dclaw_benchmark_turns.py --benchmark-dir <checkout of RL_LL_DClaw_Benchmark> \\
        --commit <its commit> --out tests/fixtures/dclaw_benchmark_turns.json
    python bench/dclaw_benchmark_turns.py --ours-only   # our side of the same measurement
"""
from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from drwkv_envs.dclaw import DClawTurnEnv  # first: picks the headless GL backend before mujoco loads
from drwkv_envs.scripted import GAIT, MAX_SWEEP, gait_action

import mujoco  # noqa: E402

SUBSTEPS = 40
STEP_SECONDS = SUBSTEPS * 0.0025
SPEED_LIMIT = math.pi  # rad/s, ROBEL's qvel_range for the D'Claw group
QPOS_RANGE = np.array([(-0.48, 0.48), (-math.pi / 3, math.pi / 3), (-math.pi / 2, math.pi / 2)] * 3)
RESET_POSE = np.array([0.0, -math.pi / 3, math.pi / 3] * 3)
CYCLES = (1, 2)
# Start angles 30 degrees apart, in [-pi, pi): the benchmark's valve hinge is limited to +-6.28 rad.
RING = tuple(round(math.pi * (k - 6) / 6, 6) for k in range(12))
FINGER_JOINTS = ("FFJ10", "FFJ11", "FFJ12", "MFJ20", "MFJ21", "MFJ22", "THJ30", "THJ31", "THJ32")


def gait_actions(cycles: int) -> list[np.ndarray]:
    return [gait_action(t) for t in range(cycles * len(GAIT))]


class BenchmarkScene:
    """One of the benchmark's turn_<k>_tactile.xml scenes, stepped with ROBEL's action pipeline."""

    def __init__(self, assets_root: Path, valve: int):
        self.model = mujoco.MjModel.from_xml_path(str(assets_root / "robel" / "dclaw" / "assets"
                                                      / f"turn_{valve}_tactile.xml"))
        self.data = mujoco.MjData(self.model)
        self.motor_hull_geoms = []
        hull_mesh = self.model.mesh("motor_hull").id
        for g in range(self.model.ngeom):
            is_mesh = self.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
            if is_mesh and self.model.geom_dataid[g] == hull_mesh:
                self.model.geom_contype[g] = self.model.geom_conaffinity[g] = 0
                self.motor_hull_geoms.append(g)
        self.finger_qpos = [int(self.model.jnt_qposadr[self.model.joint(j).id]) for j in FINGER_JOINTS]
        self.finger_act = [self.model.actuator(j).id for j in FINGER_JOINTS]
        self.valve_qpos = int(self.model.jnt_qposadr[self.model.joint("valve_OBJRx").id])

    def reset(self, start: float) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.finger_qpos] = RESET_POSE
        self.data.qpos[self.valve_qpos] = start
        mujoco.mj_forward(self.model, self.data)

    def step(self, action: np.ndarray) -> None:
        low, high = QPOS_RANGE[:, 0], QPOS_RANGE[:, 1]
        target = (low + high) / 2 + np.clip(action, -1, 1) * (high - low) / 2
        target = np.clip(target, low, high)
        current = self.data.qpos[self.finger_qpos]
        velocity = np.clip((target - current) / STEP_SECONDS, -SPEED_LIMIT, SPEED_LIMIT)
        self.data.ctrl[self.finger_act] = current + velocity * STEP_SECONDS
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)

    @property
    def valve_angle(self) -> float:
        return float(self.data.qpos[self.valve_qpos])


class OurScene:
    def __init__(self, valve: int, valve_collision: str = "hull"):
        self.env = DClawTurnEnv(valve=valve, valve_collision=valve_collision)

    def reset(self, start: float) -> None:
        self.env.reset(options={"start_angle": start})

    def step(self, action: np.ndarray) -> None:
        self.env.step(action)

    @property
    def valve_angle(self) -> float:
        return self.env.valve_angle


def turns(scene, starts=(0.0,) + RING) -> dict:
    """{"fixed": {cycles: turn}, "ring": {cycles: [turn per ring start]}} in radians."""
    out = {"fixed": {}, "ring": {}}
    longest = gait_actions(max(CYCLES))
    for which, start_list in (("fixed", [0.0]), ("ring", list(RING))):
        per_cycles = {c: [] for c in CYCLES}
        for start in start_list:
            scene.reset(start)
            for t, action in enumerate(longest, start=1):
                scene.step(action)
                if t % len(GAIT) == 0 and t // len(GAIT) in per_cycles:
                    per_cycles[t // len(GAIT)].append(round(scene.valve_angle - start, 4))
        out[which] = {str(c): (v[0] if which == "fixed" else v) for c, v in per_cycles.items()}
    return out


def _patched_copy(checkout: Path) -> Path:
    """A temporary copy of the benchmark's robel/ tree with the XML declarations removed."""
    tmp = Path(tempfile.mkdtemp(prefix="dclaw_benchmark_"))
    shutil.copytree(checkout / "robel", tmp / "robel")
    for path in (tmp / "robel").rglob("*.xml"):
        text = path.read_text()
        path.write_text(re.sub(r"<\?xml[^>]*\?>", "", text))
    return tmp


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--benchmark-dir", type=Path, help="a checkout of RL_LL_DClaw_Benchmark")
    parser.add_argument("--commit", default="", help="the checkout's commit, recorded in the fixture")
    parser.add_argument("--out", type=Path, help="write the fixture JSON here")
    parser.add_argument("--ours-only", action="store_true", help="print only our v1's turns")
    parser.add_argument("--valve-collision", default="hull", choices=("hull", "exact"))
    args = parser.parse_args(argv)

    ours = {v: turns(OurScene(v, args.valve_collision)) for v in range(10)}
    if args.ours_only:
        for v, t in ours.items():
            print(f"T{v} ours fixed {t['fixed']} ring-mean "
                  f"{ {c: round(float(np.mean(x)), 3) for c, x in t['ring'].items()} }")
        return
    if args.benchmark_dir is None:
        parser.error("--benchmark-dir is required unless --ours-only")
    root = _patched_copy(args.benchmark_dir)
    try:
        bench = {v: turns(BenchmarkScene(root, v)) for v in range(10)}
    finally:
        shutil.rmtree(root, ignore_errors=True)
    for v in range(10):
        b, o = bench[v], ours[v]
        print(f"T{v}: fixed 1 cycle bench {b['fixed']['1']:+.3f} ours {o['fixed']['1']:+.3f} | "
              f"2 cycles bench {b['fixed']['2']:+.3f} ours {o['fixed']['2']:+.3f} | ring mean 2 cycles "
              f"bench {np.mean(b['ring']['2']):+.3f} ours {np.mean(o['ring']['2']):+.3f}")
        print("    ring 2 cycles bench", " ".join(f"{x:+.2f}" for x in b["ring"]["2"]))
        print("    ring 2 cycles ours ", " ".join(f"{x:+.2f}" for x in o["ring"]["2"]))
    if args.out:
        fixture = {
            "provenance": {
                "repository": "https://github.com/fanyangcmu/RL_LL_DClaw_Benchmark",
                "commit": args.commit,
                "files": "robel/dclaw/assets/turn_<k>_tactile.xml (valves robel/robel-scenes/dclaw_stations)",
                "mujoco": mujoco.__version__,
                "method": ("benchmark MJCF loaded under the mujoco bindings with XML declarations removed "
                           "and "
                           "the station motor hull's contacts switched off; ROBEL's action pipeline (map to "
                           "commanded ranges, clip, limit to pi rad/s x 0.1 s from the current joint "
                           "position, 40 x 2.5 ms); reset to (0, -pi/3, pi/3) x 3 at the start angle; "
                           "open-loop drwkv_envs.scripted.gait_action(t), t = 0..15"),
                "script": "bench/dclaw_benchmark_turns.py",
            },
            "gait": [list(step) for step in GAIT],
            "gait_sweep": MAX_SWEEP,
            "ring_starts": list(RING),
            "cycles": list(CYCLES),
            "turns": {f"T{v}": bench[v] for v in range(10)},
        }
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(fixture, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
