"""D'Claw valve-turning environments: API, model facts, reward, determinism, physics, bad input."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import drwkv  # noqa: F401  (registers the ids)
from drwkv_envs import ALL_IDS, env_id, registration
from drwkv_envs import dclaw, mjcf as claw, scripted, task, valves
import mujoco  # noqa: E402  (after drwkv_envs.dclaw, which picks the headless GL backend)

PI = math.pi


@pytest.fixture(scope="module")
def fixed_envs():
    """One fixed-task env per valve, shared by the tests of this module (reset before every use)."""
    envs = [dclaw.DClawTurnEnv(valve=v) for v in range(valves.NUM_VALVES)]
    yield envs
    for env in envs:
        env.close()


def hold_reset_pose():
    return scripted.joint_action(claw.RESET_POSE)


# --------------------------------------------------------------------------------------------------
# registration and gymnasium API
# --------------------------------------------------------------------------------------------------
def test_all_twenty_ids_are_registered_with_string_entry_points():
    assert len(ALL_IDS) == 20 and registration.NUM_VALVES == valves.NUM_VALVES
    for v in range(10):
        for randomize in (False, True):
            spec = gym.spec(env_id(v, randomize))
            assert spec.entry_point == "drwkv_envs.dclaw:DClawTurnEnv"
            assert spec.kwargs == {"valve": v, "randomize": randomize}
            assert spec.max_episode_steps == 40
    assert env_id(3) == "drwkv/DClawTurnFixed-T3-v1" and env_id(9, True) == "drwkv/DClawTurnRandom-T9-v1"
    registration.register_envs()  # idempotent: no error, nothing re-registered
    assert sum(1 for k in gym.registry if k.startswith("drwkv/DClawTurn")) == 20


def test_import_drwkv_does_not_import_mujoco():
    code = "import sys, drwkv, gymnasium; assert 'drwkv/DClawTurnFixed-T0-v1' in gymnasium.registry; " \
           "assert 'mujoco' not in sys.modules, 'mujoco imported'"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_gymnasium_plugin_entry_point_registers_the_ids():
    # What a plugin loader does with the installed package's metadata, in a fresh process: load the
    # `gymnasium.envs` entry point and call it inside its namespace; no mujoco is imported.
    code = (
        "import sys, importlib.metadata as md, gymnasium\n"
        "from gymnasium.envs.registration import namespace\n"
        "(ep,) = [e for e in md.entry_points(group='gymnasium.envs') if e.name == 'drwkv']\n"
        "assert ep.value == 'drwkv_envs.registration:register_envs', ep.value\n"
        "with namespace(ep.name):\n"
        "    ep.load()()\n"
        "assert sum(1 for k in gymnasium.registry if k.startswith('drwkv/DClawTurn')) == 20\n"
        "assert 'drwkv' not in sys.modules and 'mujoco' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.parametrize("name", ALL_IDS)
def test_check_env(name):
    env = gym.make(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium warns about the (intended) infinite observation bounds
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_check_env_with_rendering():
    env = gym.make("drwkv/DClawTurnRandom-T5-v1", render_mode="rgb_array", width=96, height=80)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (80, 96, 3) and frame.dtype == np.uint8
    assert frame.std() > 10  # a real picture, not a blank buffer
    env.close()


def test_spaces_and_observation_layout(fixed_envs):
    env = fixed_envs[4]
    assert env.action_space.shape == (9,) and env.observation_space.shape == (21,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(obs[:9], np.tile(claw.RESET_POSE, 3), atol=1e-6)
    np.testing.assert_array_equal(obs[9:18], 0)
    assert obs[18] == pytest.approx(1.0) and obs[19] == pytest.approx(0.0, abs=1e-7)
    # ROBEL keeps the target as float32(-pi), just beyond -pi: the first error is +3.1415926, not -pi.
    assert info["angle_error"] == pytest.approx(3.1415926, abs=5e-8) and obs[20] == np.float32(3.1415925)
    assert env.target_angle == float(np.float32(-PI))
    for _ in range(3):
        obs, *_ = env.step(scripted.gait_action(_))
    angle = env.valve_angle
    np.testing.assert_allclose(obs[:9], env.data.qpos[:9], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(obs[9:18], env.data.qvel[:9], rtol=1e-5, atol=1e-5)
    assert obs[18] == pytest.approx(math.cos(angle), abs=1e-6)
    assert obs[19] == pytest.approx(math.sin(angle), abs=1e-6)
    assert obs[20] == pytest.approx(task.wrap_angle(env.target_angle - angle), abs=1e-6)


def test_episode_is_40_steps_of_100_ms_truncated_never_terminated():
    env = gym.make("drwkv/DClawTurnFixed-T2-v1")
    env.reset(seed=1)
    assert env.unwrapped.model.opt.timestep == pytest.approx(0.0025)
    for t in range(1, 41):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (t == 40)
    assert env.unwrapped.data.time == pytest.approx(4.0)
    env.close()


# --------------------------------------------------------------------------------------------------
# the model: robot and valves
# --------------------------------------------------------------------------------------------------
def test_claw_kinematics_actuators_and_limits(fixed_envs):
    m = fixed_envs[0].model
    assert m.nu == 9 and m.nq == 10 and m.nv == 10
    for k in range(3):
        base = m.body(f"finger{k}")
        assert np.hypot(*base.pos[:2]) == pytest.approx(0.06)
        assert base.pos[2] == pytest.approx(0.335)
        assert np.linalg.norm(m.body(f"finger{k}_link0").pos) == pytest.approx(0.014)
        assert np.linalg.norm(m.body(f"finger{k}_link1").pos) == pytest.approx(0.0675)
        assert np.linalg.norm(m.body(f"finger{k}_link2").pos) == pytest.approx(0.068)
        tip = m.geom(f"f{k}_tip")
        assert tip.size[:2] == pytest.approx([0.011, 0.02])
        angle = math.atan2(base.pos[1], base.pos[0]) % (2 * PI)
        assert angle == pytest.approx(math.radians((60, 300, 180)[k]))  # FF, MF, TH
        assert tip.pos[2] - tip.size[1] - tip.size[0] == pytest.approx(-0.084)  # capsule ends 84 mm down
        for j, (lo, hi) in enumerate(claw.JOINT_RANGES):
            joint = m.joint(f"f{k}_j{j}")
            assert joint.range == pytest.approx(claw.JOINT_LIMITS[j])
            assert joint.damping[0] == pytest.approx(0.1) and joint.armature[0] == pytest.approx(0.001)
            act = m.actuator(f"a_f{k}_j{j}")
            assert act.ctrlrange == pytest.approx([lo, hi])
            assert act.gainprm[0] == pytest.approx(10.0) and act.biasprm[1] == pytest.approx(-10.0)
            assert not m.actuator_forcelimited[act.id]  # no force cap, as in the benchmark
    assert claw.JOINT_RANGES == ((-0.48, 0.48), (-PI / 3, PI / 3), (-PI / 2, PI / 2))
    assert claw.JOINT_LIMITS == ((-0.45, 1.35), (-2.0, 2.0), (-2.0, 2.0))
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and m.opt.iterations == 50
    assert all(m.geom_condim[g] == 4 and m.geom_margin[g] == pytest.approx(0.0005)
               for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g])
    hinge = m.joint("valve_hinge")
    assert hinge.type[0] == mujoco.mjtJoint.mjJNT_HINGE and hinge.axis == pytest.approx([0, 0, 1])
    assert hinge.damping[0] == pytest.approx(0.1)
    # Fingers collide with the valve and with each other, never with the mount or the table.
    finger = [i for i in range(m.ngeom) if m.geom_contype[i]]
    valve_body = m.body("valve").id
    assert finger and all(m.geom_conaffinity[i] == 1 for i in finger)
    assert all(m.geom_bodyid[i] == valve_body for i in range(m.ngeom)
               if m.geom_conaffinity[i] and not m.geom_contype[i])
    assert m.body_mass[valve_body] == pytest.approx(0.091 * 0.091 * 0.027 * 1000, rel=1e-3)  # density 1000


def _valve_extent(env) -> np.ndarray:
    """Bounding-box size (x, y, z) in metres of the valve's collision geoms, valve at angle 0."""
    m, d = env.model, env.data
    env.set_state(np.tile(claw.RESET_POSE, 3), valve_angle=0.0)
    points = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] != m.body("valve").id:
            continue
        pos, rot, size = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g]
        kind = m.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size
            points += list(pos + corners @ rot.T)
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            axis = rot[:, 2] * size[1]
            for end in (pos - axis, pos + axis):
                points += [end - size[0], end + size[0]]
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:  # vertical in our valves
            points += [pos - [size[0], size[0], size[1]], pos + [size[0], size[0], size[1]]]
        elif kind == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = m.geom_dataid[g]
            start, count = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
            points += list(pos + m.mesh_vert[start:start + count] @ rot.T)
        else:
            raise AssertionError(f"unexpected valve geom type {kind}")
    points = np.array(points)
    return points.max(axis=0) - points.min(axis=0)


# Bounding boxes (mm) of the benchmark's valves; T3/T4 follow from their capsule sizes (prongs at
# 0/120/240 degrees) and the 55 mm hub below the prongs' axis.
EXPECTED_MM = {
    0: (91, 91, 27), 1: (91, 181, 54), 2: (39, 181, 54),
    3: (1000 * (0.094 + 0.073 / 2 + 0.021), 2000 * (0.073 * math.sin(2 * math.pi / 3) + 0.021), 76),
    4: (190, 190, 76),
    5: (93, 106, 73), 6: (117, 102, 73), 7: (120, 114, 73), 8: (105, 120, 73), 9: (110, 105, 73),
}


@pytest.mark.parametrize("valve", range(10))
def test_valve_sizes_match_the_benchmark(fixed_envs, valve):
    size_mm = _valve_extent(fixed_envs[valve]) * 1000
    np.testing.assert_allclose(size_mm, EXPECTED_MM[valve], rtol=0.04, atol=1.0)
    exact = dclaw.DClawTurnEnv(valve=valve, valve_collision="exact")
    np.testing.assert_allclose(_valve_extent(exact) * 1000, EXPECTED_MM[valve], rtol=0.04, atol=1.0)


@pytest.mark.parametrize("valve,clearance_mm", [(0, 27), (1, 27), (2, 27), (3, 25), (4, 25)]
                         + [(v, 37) for v in range(5, 10)])
def test_valve_tops_sit_the_benchmarks_height_above_a_stretched_fingertip(fixed_envs, valve, clearance_mm):
    env = fixed_envs[valve]
    env.set_state(np.zeros(9), valve_angle=0.0)
    m, d = env.model, env.data
    lowest_tip = min(d.geom_xpos[m.geom(f"f{k}_tip").id][2] - TIP_HALF_AND_RADIUS for k in range(3))
    top = max(_valve_points_z(env))
    assert 1000 * (top - lowest_tip) == pytest.approx(clearance_mm, abs=0.05)
    assert claw.valve_top(valve) == pytest.approx(top, abs=1e-6)


TIP_HALF_AND_RADIUS = claw.TIP_HALF_LENGTH + claw.TIP_RADIUS


def _valve_points_z(env):
    m, d = env.model, env.data
    for g in range(m.ngeom):
        if m.geom_bodyid[g] == m.body("valve").id and m.geom_conaffinity[g]:
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
                a, n = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
                yield from (d.geom_xpos[g] + m.mesh_vert[a:a + n] @ d.geom_xmat[g].reshape(3, 3).T)[:, 2]
            elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                yield d.geom_xpos[g][2] + m.geom_size[g][2]
            elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:  # horizontal
                yield d.geom_xpos[g][2] + m.geom_size[g][0]
            else:  # vertical cylinder
                yield d.geom_xpos[g][2] + m.geom_size[g][1]


def test_valve_orientation_at_angle_zero_follows_the_benchmark(fixed_envs):
    """T3's prongs sit between the fingers; T1/T2's lever and T5/T6/T8's corners 30 degrees off them."""
    fingers = np.radians([60.0, 300.0, 180.0])

    def off_fingers(directions_deg):
        d = np.radians(directions_deg)[:, None]
        return np.degrees(np.abs(np.angle(np.exp(1j * (d - fingers[None, :]))))).min()

    prongs = [math.degrees(math.atan2(*fixed_envs[3].model.geom(f"valve_prong{k}").pos[1::-1]))
              for k in range(3)]
    assert sorted(round(p) % 360 for p in prongs) == [0, 120, 240]
    assert off_fingers(np.array(prongs)) == pytest.approx(60.0, abs=0.5)
    for valve, corners in [(5, 6), (6, 3), (8, 6)]:
        outline = _outline_corners(fixed_envs[valve], corners)
        assert off_fingers(outline) == pytest.approx(30.0, abs=3.0), valve
    assert off_fingers(np.array([90.0, 270.0])) == pytest.approx(30.0)  # T1/T2 lie along y
    assert _valve_extent(fixed_envs[2])[1] > 4 * _valve_extent(fixed_envs[2])[0]
    assert sorted(round(a) % 360 for a in _outline_corners(fixed_envs[7], 5)) == [54, 126, 198, 270, 342]


def _outline_corners(env, count):
    """Directions (degrees) of the ``count`` valve vertices farthest from the valve's own centre."""
    m = env.model
    env.set_state(np.tile(claw.RESET_POSE, 3), valve_angle=0.0)
    g = next(g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body("valve").id
             and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH)
    a, n = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
    xy = (env.data.geom_xmat[g].reshape(3, 3) @ m.mesh_vert[a:a + n].T).T[:, :2]
    angles = np.degrees(np.arctan2(xy[:, 1], xy[:, 0]))
    radius = np.hypot(xy[:, 0], xy[:, 1])
    corners = sorted({round(a, 1) % 360 for a, r in zip(angles, radius) if r > 0.99 * radius.max()})
    assert len(corners) == count, corners
    return np.array(corners)


def test_three_prong_and_cross_capsules(fixed_envs):
    m = fixed_envs[3].model
    prongs = [m.geom(f"valve_prong{k}") for k in range(3)]
    for p in prongs:
        assert p.size[:2] == pytest.approx([0.021, 0.035])
        assert np.hypot(*p.pos[:2]) == pytest.approx(0.038)
    assert m.geom("valve_hub").size[0] == pytest.approx(0.02)
    m4 = fixed_envs[4].model
    for k in range(2):
        assert m4.geom(f"valve_arm{k}").size[:2] == pytest.approx([0.021, 0.074])


def _ray_hits_valve(env, x: float, y: float) -> bool:
    m, d = env.model, env.data
    geomid = np.array([-1], dtype=np.int32)
    mujoco.mj_ray(m, d, np.array([x, y, claw.valve_top(env.valve) + 0.05]), np.array([0.0, 0.0, -1.0]),
                  None, 1, -1, geomid)
    return geomid[0] >= 0 and m.geom_bodyid[geomid[0]] == m.body("valve").id


@pytest.mark.parametrize("valve,points", [(9, 5), (5, 6)])
def test_star_and_hexagram_are_concave_when_exact_and_hulls_by_default(valve, points):
    """Exact: a ray into a notch between two points misses, one at a point hits. Hull (the benchmark's,
    the default): the notch is filled, so both hit."""
    exact = dclaw.DClawTurnEnv(valve=valve, valve_collision="exact")
    hull = dclaw.DClawTurnEnv(valve=valve)
    outer = 0.0578 if valve == 9 else 0.053
    for env in (exact, hull):
        env.set_state(np.tile(claw.RESET_POSE, 3), valve_angle=0.0)
    offset = np.array(valves.HINGE_OFFSETS[valve])
    for k in range(points):
        tip = PI / 2 + 2 * PI * k / points
        notch = tip + PI / points
        at_tip = offset + 0.8 * outer * np.array([math.cos(tip), math.sin(tip)])
        in_notch = offset + 0.75 * outer * np.array([math.cos(notch), math.sin(notch)])
        assert _ray_hits_valve(exact, *at_tip) and _ray_hits_valve(hull, *at_tip)
        assert not _ray_hits_valve(exact, *in_notch)
        assert _ray_hits_valve(hull, *in_notch)
    assert len(valves.valve_spec(valve, "exact").geoms) >= 2 and len(valves.valve_spec(valve).geoms) == 1


def test_lever_knob_hull_fills_its_top_layer():
    exact = dclaw.DClawTurnEnv(valve=1, valve_collision="exact")
    hull = dclaw.DClawTurnEnv(valve=1)
    for env in (exact, hull):
        env.set_state(np.tile(claw.RESET_POSE, 3), valve_angle=0.0)
    beside_lever = (0.03, 0.02)  # over the knob, beside the lever: the top layer is empty there
    geomid = np.array([-1], dtype=np.int32)
    depth = {}
    for name, env in (("exact", exact), ("hull", hull)):
        start = np.array([*beside_lever, claw.valve_top(1) + 0.05])
        down = np.array([0.0, 0.0, -1.0])
        depth[name] = mujoco.mj_ray(env.model, env.data, start, down, None, 1, -1, geomid)
    assert depth["hull"] == pytest.approx(0.05, abs=1e-3)  # hits the top face
    assert depth["exact"] == pytest.approx(0.05 + 0.027, abs=1e-3)  # passes the lever layer, hits the knob


@pytest.mark.parametrize("bad", ["convex", "", None, 1, "HULL"])
def test_bad_valve_collision_names_the_argument(bad):
    with pytest.raises(ValueError, match="valve_collision must be one of"):
        dclaw.DClawTurnEnv(valve=0, valve_collision=bad)
    with pytest.raises(ValueError, match="valve_collision"):
        gym.make("drwkv/DClawTurnFixed-T0-v1", valve_collision=bad)


def test_bad_valve_index():
    for bad in (-1, 10, 2.0, "3", True):
        with pytest.raises(ValueError, match="valve must be an int in 0..9"):
            dclaw.DClawTurnEnv(valve=bad)
    assert dclaw.DClawTurnEnv(valve=np.int64(4)).valve == 4


# --------------------------------------------------------------------------------------------------
# task: reward terms, success, random variant
# --------------------------------------------------------------------------------------------------
def test_reward_terms_against_hand_computed_state():
    reset = np.tile(claw.RESET_POSE, 3)
    qpos = reset + np.array([0.3, 0, 0, 0, 0.4, 0, 0, 0, 0])
    qvel = np.array([0.2, -0.6, 0.7, 0.0, 0.49, -0.5, 0, 0, 0])
    terms = task.reward_terms(qpos, qvel, reset, error=0.05)
    assert terms["target_dist_cost"] == pytest.approx(-0.25)
    assert terms["pose_diff_cost"] == pytest.approx(-0.5)  # sqrt(0.3^2 + 0.4^2)
    assert terms["joint_vel_cost"] == pytest.approx(-math.sqrt(0.36 + 0.49 + 0.25))  # |v| >= 0.5 only
    assert terms["bonus_small"] == 10 and terms["bonus_big"] == 50
    terms = task.reward_terms(reset, np.zeros(9), reset, error=-0.2)
    assert terms == {"target_dist_cost": pytest.approx(-1.0), "pose_diff_cost": 0.0, "joint_vel_cost": 0.0,
                     "bonus_small": 10.0, "bonus_big": 0.0}
    terms = task.reward_terms(reset, np.zeros(9), reset, error=0.3)
    assert terms["bonus_small"] == 0 and terms["bonus_big"] == 0
    assert task.is_success(0.099) and task.is_success(-0.099) and not task.is_success(0.1)
    assert task.angle_error(PI, -PI + 0.05) == pytest.approx(-0.05)  # wraps the short way round
    assert task.angle_error(PI, 0.0) == pytest.approx(-PI)
    assert task.wrap_angle(3 * PI / 2) == pytest.approx(-PI / 2)


def test_env_reports_reward_terms_of_a_set_state(fixed_envs):
    env = fixed_envs[7]
    env.reset()
    reset = np.tile(claw.RESET_POSE, 3)
    qpos = reset + np.array([0, 0, 0, 0.2, 0, 0, 0, 0, -0.1])
    qvel = np.array([1.0, 0, 0, 0, 0, 0, 0, 0, -2.0])
    obs = env.set_state(qpos, qvel, valve_angle=-PI + 0.08)  # 0.08 short of the target pi, other way round
    info = env.state_info()
    assert info["angle_error"] == pytest.approx(-0.08, abs=1e-6) and obs[20] == pytest.approx(-0.08, abs=1e-6)
    assert info["success"] and info["is_success"]
    assert info["target_dist_cost"] == pytest.approx(-0.4, abs=1e-5)
    assert info["pose_diff_cost"] == pytest.approx(-math.sqrt(0.05))
    assert info["joint_vel_cost"] == pytest.approx(-math.sqrt(5.0))
    assert info["bonus_small"] == 10 and info["bonus_big"] == 50


def test_step_reward_is_the_sum_of_the_info_terms(fixed_envs):
    env = fixed_envs[8]
    env.reset()
    for t in range(6):
        obs, reward, _, _, info = env.step(scripted.gait_action(t))
        assert reward == pytest.approx(sum(info[k] for k in task.REWARD_TERMS))
        expected = task.reward_terms(env.data.qpos[:9], env.data.qvel[:9], np.tile(claw.RESET_POSE, 3),
                                     info["angle_error"])
        assert {k: info[k] for k in task.REWARD_TERMS} == pytest.approx(expected)
        assert info["angle_error"] == pytest.approx(obs[20], abs=1e-6)
        assert info["success"] == (abs(info["angle_error"]) < 0.1)


def test_fixed_task_starts_at_zero_with_target_pi(fixed_envs):
    env = fixed_envs[1]
    for seed in (0, 1, 2):
        env.reset(seed=seed)
        assert env.valve_angle == 0.0 and env.target_angle == float(np.float32(-PI))


def test_random_task_ranges():
    env = gym.make("drwkv/DClawTurnRandom-T6-v1").unwrapped
    starts, targets = [], []
    for seed in range(60):
        env.reset(seed=seed)
        starts.append(env.valve_angle)
        targets.append(env.target_angle)
    starts, targets = np.array(starts), np.array(targets)
    targets = np.mod(targets, 2 * PI)  # stored wrapped into [-pi, pi)
    assert np.all(np.abs(starts) <= PI / 3) and np.all(np.abs(targets - PI) <= PI / 3 + 1e-6)
    assert starts.std() > 0.3 and targets.std() > 0.3  # spread over the ranges (uniform std is 0.6)
    env.reset(options={"start_angle": 0.5, "target_angle": 2.0})
    assert env.valve_angle == 0.5 and env.target_angle == float(np.float32(2.0))
    env.reset(options={"target_angle": 4.0})  # wrapped into [-pi, pi) and kept as float32, as ROBEL does
    assert env.target_angle == float(np.float32(4.0 - 2 * PI))
    with pytest.raises(ValueError, match="unknown options"):
        env.reset(options={"start": 0.5})


# --------------------------------------------------------------------------------------------------
# determinism
# --------------------------------------------------------------------------------------------------
def _rollout(env, seed, steps=12):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs]
    rewards = []
    for _ in range(steps):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, 9).astype(np.float32))
        out.append(obs)
        rewards.append(reward)
    return np.array(out), np.array(rewards)


def test_reset_seed_makes_episodes_exactly_reproducible():
    a = gym.make("drwkv/DClawTurnRandom-T9-v1")
    b = gym.make("drwkv/DClawTurnRandom-T9-v1")
    obs_a, rew_a = _rollout(a, seed=123)
    _rollout(a, seed=5)  # an episode in between must not leak into the next seeded one
    obs_b, rew_b = _rollout(b, seed=123)
    obs_a2, rew_a2 = _rollout(a, seed=123)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    np.testing.assert_array_equal(obs_a, obs_a2)
    np.testing.assert_array_equal(rew_a, rew_a2)
    obs_c, _ = _rollout(b, seed=124)
    assert not np.array_equal(obs_a[0], obs_c[0])  # another seed, another start
    a.close()
    b.close()


def test_reset_noise_perturbs_only_the_fingers_reproducibly_and_is_held():
    quiet = gym.make("drwkv/DClawTurnFixed-T3-v1").unwrapped
    noisy = gym.make("drwkv/DClawTurnFixed-T3-v1", reset_noise_scale=0.2).unwrapped
    base, _ = quiet.reset(seed=7)
    starts = []
    for seed in range(20):
        obs, _ = noisy.reset(seed=seed)
        offset = obs[:9] - base[:9]
        assert np.all(np.abs(offset) <= 0.2 + 1e-6) and np.abs(offset).max() > 0.02
        np.testing.assert_array_equal(obs[9:], base[9:])  # valve, velocities and error untouched
        starts.append(obs[:9])
    assert np.std(np.array(starts), axis=0).min() > 0.05  # spread over the +-0.2 range (std 0.115)
    again, _ = noisy.reset(seed=3)
    np.testing.assert_array_equal(again[:9], starts[3])
    # The commanded targets start at the noisy pose, so the claw holds it rather than snapping back.
    np.testing.assert_allclose(noisy._target_ctrl, np.clip(again[:9], noisy._ctrl_low, noisy._ctrl_high),
                               atol=1e-6)
    # Noise 0 is the plain environment, episode for episode.
    zero = gym.make("drwkv/DClawTurnFixed-T3-v1", reset_noise_scale=0.0)
    np.testing.assert_array_equal(_rollout(zero, seed=4)[0], _rollout(quiet, seed=4)[0])
    for bad in (-0.1, 0.6, float("nan"), "0.1"):
        with pytest.raises(ValueError, match="reset_noise_scale"):
            gym.make("drwkv/DClawTurnFixed-T3-v1", reset_noise_scale=bad)


# --------------------------------------------------------------------------------------------------
# physics sanity
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("start", [0.0, 0.7])
def test_untouched_valve_stays_still(fixed_envs, start):
    for env in fixed_envs:
        env.reset(options={"start_angle": start})
        for _ in range(20):
            env.step(hold_reset_pose())
        assert abs(env.valve_angle - start) < 1e-6
        assert env.data.ncon == 0


def _min_finger_valve_distance(env) -> float:
    m, d = env.model, env.data
    valve = m.body("valve").id
    valve_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == valve and m.geom_conaffinity[g]]
    fingers = [g for g in range(m.ngeom) if m.geom_contype[g] and g not in valve_geoms]
    return min(mujoco.mj_geomDistance(m, d, f, v, 0.05, None) for f in fingers for v in valve_geoms)


def test_scripted_motion_turns_every_valve_without_passing_through(fixed_envs):
    # From -30 degrees: at 0 the benchmark's T3/T5/T8 barely turn under this gait (and at +30 its T6),
    # and so do ours (tests/envs/test_dclaw_benchmark.py compares the turns).
    for env in fixed_envs:
        env.reset(options={"start_angle": -PI / 6})
        deepest = 0.0
        for t in range(16):  # two gait cycles
            env.step(scripted.gait_action(t))
            deepest = min(deepest, _min_finger_valve_distance(env))
        turned = env.valve_angle
        assert turned > -PI / 6 + 0.3, f"valve {env.valve} turned only {turned + PI / 6:.3f} rad"
        # the mirrored gait turns it the other way
        env.reset(options={"start_angle": PI / 6})
        for t in range(16):
            env.step(scripted.gait_action(t, sweep=-scripted.MAX_SWEEP))
            deepest = min(deepest, _min_finger_valve_distance(env))
        assert env.valve_angle < PI / 6 - 0.02, f"valve {env.valve}: {env.valve_angle - PI / 6:.3f} rad"
        # contacts are soft in MuJoCo (v1 uses the default softness, as the benchmark): a finger may sink
        # a few millimetres, never through
        assert deepest > -0.005, f"valve {env.valve}: finger {1000 * -deepest:.1f} mm inside the valve"


def test_fingers_pressing_down_rest_on_the_valve_top(fixed_envs):
    """Fingertips hovering over the valve centre and driven down stop on the top face."""
    for env in fixed_envs:
        env.reset()
        env.set_state(np.tile([0.0, 0.0, 1.2], 3))  # tips tilted inwards, above the top face
        tips = [env.model.site(f"f{k}_tip").id for k in range(3)]
        top = claw.valve_top(env.valve)
        assert min(env.data.site_xpos[s][2] for s in tips) > top + 0.01
        for _ in range(8):
            env.step(scripted.joint_action((0.0, 0.3, -0.2)))  # a pose 20+ mm below the top face
            assert _min_finger_valve_distance(env) > -0.005
        lowest = min(env.data.site_xpos[s][2] for s in tips)
        assert env.data.ncon > 0
        # flat tops over the centre; bars, prongs and cross can slip off, and so can the hexagram's hull,
        # whose edge passes just inside the tips
        if env.valve not in (1, 2, 3, 4, 5):
            assert lowest > top - 0.004, f"valve {env.valve}: tip {lowest - top:.4f} m"


def test_scripted_turner_reduces_the_error():
    env = dclaw.DClawTurnEnv(valve=7)
    policy = scripted.ScriptedTurner()
    obs, _ = env.reset(seed=0)
    policy.reset()
    for _ in range(40):
        obs, _, _, _, info = env.step(policy(obs))
    assert abs(info["angle_error"]) < 1.0


def test_scripted_turner_bench_counts_the_env_success():
    """bench/scripted_turner.py (the figure in docs/environments.md) runs and scores with the env's success."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "bench" / "scripted_turner.py"
    spec = importlib.util.spec_from_file_location("scripted_turner_bench", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    registration.register_envs()
    for seed in (1000, 1001):
        successes, median_error, _ = bench.run_valve(7, [seed])
        assert successes == int(median_error < task.SUCCESS_THRESHOLD)


# --------------------------------------------------------------------------------------------------
# actions
# --------------------------------------------------------------------------------------------------
def test_action_maps_to_joint_ranges_with_speed_bound(fixed_envs):
    env = fixed_envs[0]
    env.reset()
    reset = np.tile(claw.RESET_POSE, 3)
    env.step(np.ones(9, dtype=np.float32))
    max_delta = PI * 0.1
    np.testing.assert_allclose(env.data.ctrl, np.minimum(reset + max_delta, env.model.actuator_ctrlrange[:, 1]))
    for _ in range(10):
        env.step(np.ones(9, dtype=np.float32))
    np.testing.assert_allclose(env.data.ctrl, env.model.actuator_ctrlrange[:, 1])
    big = np.full(9, 5.0)
    env.step(big)  # out of range but finite: clipped to the action space
    np.testing.assert_allclose(env.data.ctrl, env.model.actuator_ctrlrange[:, 1])
    np.testing.assert_array_equal(big, 5.0)  # the caller's array is not clipped in place
    before = env.data.qpos[:9].copy()
    env.step(np.zeros(9))  # measured from where the joints are, not from the previous target
    np.testing.assert_allclose(env.data.ctrl, np.clip(np.maximum(before - max_delta, 0),
                                                      *env.model.actuator_ctrlrange.T), atol=1e-12)


def test_a_blocked_fingers_target_stays_within_one_step_of_the_finger(fixed_envs):
    """ROBEL bounds each step's target to pi rad/s x 0.1 s from the *current* joint position, so a
    finger held back by the valve cannot build up a target far ahead of it (v0 measured from the
    previous target and let it run up to 1.3 rad ahead)."""
    env = fixed_envs[2]
    env.reset()
    worst = 0.0
    for t in range(16):
        before = env.data.qpos[:9].copy()
        env.step(scripted.gait_action(t))
        assert np.all(np.abs(env.data.ctrl - before) <= PI * 0.1 + 1e-9)
        worst = max(worst, np.abs(env.data.ctrl - env.data.qpos[:9]).max())
    assert worst < 0.45


@pytest.mark.parametrize("bad,match", [
    (np.zeros(8), r"shape \(9,\)"),
    (np.zeros((1, 9)), r"shape \(9,\)"),
    (np.zeros(10), r"shape \(9,\)"),
    (np.array([np.nan] + [0.0] * 8), "finite"),
    (np.array([0.0] * 8 + [np.inf]), "finite"),
    ([0.0] * 8 + [-np.inf], "finite"),
    ("turn", "9 numbers"),
    (None, "shape"),
])
def test_bad_actions_raise_and_leave_the_simulation_untouched(fixed_envs, bad, match):
    env = fixed_envs[3]
    env.reset()
    env.step(scripted.gait_action(0))
    qpos, ctrl, time = env.data.qpos.copy(), env.data.ctrl.copy(), env.data.time
    with pytest.raises(ValueError, match=match):
        env.step(bad)
    np.testing.assert_array_equal(env.data.qpos, qpos)
    np.testing.assert_array_equal(env.data.ctrl, ctrl)
    assert env.data.time == time
    env.step(scripted.gait_action(1))  # still usable
    assert np.isfinite(env.data.qpos).all()


# --------------------------------------------------------------------------------------------------
# headless rendering backend
# --------------------------------------------------------------------------------------------------
def _backend_after_import(env_overrides: dict) -> str:
    environ = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY",
                                                               "WAYLAND_DISPLAY")}
    environ.update(env_overrides)
    code = "import os, drwkv_envs.dclaw; print(os.environ.get('MUJOCO_GL'))"
    out = subprocess.run([sys.executable, "-c", code], env=environ, capture_output=True, text=True,
                         check=True, timeout=120)
    return out.stdout.strip()


def test_headless_backend_is_chosen_automatically_and_user_choice_kept():
    assert _backend_after_import({}) in ("egl", "osmesa")
    assert _backend_after_import({"MUJOCO_GL": "disable"}) == "disable"
