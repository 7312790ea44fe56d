"""Our v1 D'Claw against the ten-valve benchmark's own MJCF, measured under the same open-loop gait.

The fixture holds the benchmark's valve turns, measured by bench/dclaw_benchmark_turns.py from a checkout
of fanyangcmu/RL_LL_DClaw_Benchmark (provenance inside the file); this test re-measures ours and needs no
network and no benchmark files.

Stated tolerance (contacts are chaotic where a fingertip lands near a corner, so single starts are noisy):
- the mean turn over the ring of 12 start angles, after one and after two gait cycles: within 0.15 rad
  for every valve;
- the turn from the Fixed start (angle 0) after one cycle: within 0.1 rad for every valve but T1 and T2.
  Their tops are bevelled in the benchmark's meshes and flat in ours; from the Fixed start the fingertips
  land on that bevel, and ours turn them less (0.78 vs 1.23 rad, 0.50 vs 1.37). The test holds that gap
  to what was measured so that it cannot grow unnoticed.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from drwkv_envs.dclaw import DClawTurnEnv
from drwkv_envs.scripted import GAIT, gait_action

FIXTURE = json.loads((Path(__file__).resolve().parents[1] / "fixtures" / "dclaw_benchmark_turns.json").read_text())
RING_TOLERANCE = 0.15  # rad
FIXED_TOLERANCE = 0.1  # rad
# Valve: (least, most) of benchmark minus ours from the Fixed start after one cycle, as measured.
BEVELLED_TOPS = {1: (0.3, 0.6), 2: (0.7, 1.0)}


def _our_turns(valve: int) -> dict:
    env = DClawTurnEnv(valve=valve)
    cycles = FIXTURE["cycles"]
    out = {"fixed": {}, "ring": {str(c): [] for c in cycles}}
    for which, starts in (("fixed", [0.0]), ("ring", FIXTURE["ring_starts"])):
        for start in starts:
            env.reset(options={"start_angle": start})
            for t in range(max(cycles) * len(GAIT)):
                env.step(gait_action(t))
                done = (t + 1) // len(GAIT)
                if (t + 1) % len(GAIT) == 0 and done in cycles:
                    turn = env.valve_angle - start
                    if which == "fixed":
                        out["fixed"][str(done)] = turn
                    else:
                        out["ring"][str(done)].append(turn)
    env.close()
    return out


def test_fixture_records_its_provenance_and_method():
    provenance = FIXTURE["provenance"]
    assert provenance["repository"].endswith("fanyangcmu/RL_LL_DClaw_Benchmark")
    assert len(provenance["commit"]) == 40
    assert "motor hull" in provenance["method"] and "current joint position" in provenance["method"]
    assert FIXTURE["gait"] == [list(step) for step in GAIT]  # the gait we replay is the one measured
    starts = FIXTURE["ring_starts"]
    assert len(starts) == 12 and all(-math.pi - 1e-6 <= a < math.pi for a in starts)
    assert sorted(FIXTURE["turns"]) == [f"T{v}" for v in range(10)]


@pytest.mark.parametrize("valve", range(10))
def test_v1_turns_like_the_benchmark(valve):
    bench = FIXTURE["turns"][f"T{valve}"]
    ours = _our_turns(valve)
    for cycles in ("1", "2"):
        gap = abs(np.mean(ours["ring"][cycles]) - np.mean(bench["ring"][cycles]))
        assert gap <= RING_TOLERANCE, f"T{valve}: ring mean after {cycles} cycle(s) differs by {gap:.3f} rad"
    fixed_gap = bench["fixed"]["1"] - ours["fixed"]["1"]
    if valve in BEVELLED_TOPS:
        least, most = BEVELLED_TOPS[valve]
        assert least <= fixed_gap <= most, f"T{valve}: fixed-start gap {fixed_gap:.3f} rad"
    else:
        assert abs(fixed_gap) <= FIXED_TOLERANCE, f"T{valve}: fixed-start turn differs by {fixed_gap:.3f} rad"


def test_the_benchmarks_hard_valves_barely_turn_from_the_fixed_start_in_both():
    """T3, T5 and T8 hardly move under the naive gait from angle 0 in the benchmark, and in ours."""
    for valve in (3, 5, 8):
        assert abs(FIXTURE["turns"][f"T{valve}"]["fixed"]["1"]) < 0.3
        assert abs(_our_turns(valve)["fixed"]["1"]) < 0.3
