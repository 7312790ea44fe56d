"""DClawTurnEnv: turn one of ten valves to a target angle with the three-finger D'Claw (gymnasium API).

A lean environment over the ``mujoco`` bindings (no mujoco-py, no gymnasium MujocoEnv): one
``mj_step(..., nstep=40)`` per environment step, observations written from numpy views of ``MjData``.

- observation (21, float32): 9 joint positions, 9 joint velocities, cos and sin of the valve angle, and
  the signed angle error to the target wrapped to [-pi, pi).
- action (9, float32) in [-1, 1]: joint targets mapped linearly onto the commanded joint ranges; each
  step's target may lie at most the joint speed limit (pi rad/s) times the step (0.1 s) away from the
  joint's *current position* (ROBEL's action pipeline), so a blocked finger's target cannot run ahead.
- 40 substeps of 2.5 ms per step (10 Hz); never terminated. Episodes end by truncation after
  ``registration.EPISODE_STEPS`` (40) steps, by the ``TimeLimit`` that ``gym.make`` wraps around the
  registered ids; a ``DClawTurnEnv`` made directly runs until it is reset.
- fixed task: start at 0, target pi; random task: start in +-pi/3, target pi +- pi/3. The target is
  kept as ROBEL keeps it: wrapped into [-pi, pi) and rounded to float32, so the fixed task's first
  angle error is +3.1415926 (float32(-pi) lies just beyond -pi).
- ``valve_collision``: "hull" (default; the benchmark's convex-hull valve shapes) or "exact" (the
  concave outlines as unions of convex pieces); see ``drwkv_envs.valves``.
- ``reset_noise_scale`` (default 0, as in ROBEL): uniform noise of that many radians on the nine finger
  joints at every reset (the claw then holds that pose until it acts). The fixed task is otherwise fully
  deterministic, so a deterministic policy would repeat one episode; a little noise makes a success
  *rate* measurable.

Version History
- v1: follows the ten-valve benchmark (RL_LL_DClaw_Benchmark on ROBEL) on geometry, contact and control:
  fingers FF/MF/TH at 60/300/180 degrees (clockwise; v0 had 90/210/330 counter-clockwise, so v0's qpos
  blocks are permuted relative to v1 and the published data), valve orientation at angle 0, per-valve
  top heights (27/25/37 mm above a stretched fingertip; v0: 35 mm for all), per-step target change
  measured from the current joint position (v0: from the previous target), elliptic cones, condim 4,
  0.5 mm margin, 50 solver iterations, finger-finger contact, convex-hull valve collision by default,
  valve density 1000 (v0: 400), fingertip capsule ending 84 mm past the last joint (v0: 76),
  hard joint limits j0 -0.45..1.35 and j1/j2 +-2, float32 target, no actuator force cap (v0: 3 N m).
- v0: first version (removed; its experts and datasets do not transfer).
"""
from __future__ import annotations

import math

from drwkv_envs.gl_backend import choose_headless_gl_backend

choose_headless_gl_backend()  # before mujoco's first import, which fixes the GL backend

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402

from drwkv_envs import mjcf as claw  # noqa: E402
from drwkv_envs import task  # noqa: E402
from drwkv_envs.actions import checked_action  # noqa: E402

SUBSTEPS = 40
CONTROL_DT = SUBSTEPS * claw.TIMESTEP  # 0.1 s
JOINT_SPEED_LIMIT = math.pi  # rad/s
FIXED_START, FIXED_TARGET = 0.0, math.pi
RANDOM_RANGE = math.pi / 3
NUM_JOINTS = 9
OBS_DIM = 21


def robel_target(angle: float) -> float:
    """A target angle as ROBEL stores it: wrapped into [-pi, pi), then rounded to float32."""
    return float(np.float32(task.wrap_angle(float(angle))))


class DClawTurnEnv(gym.Env):
    """Turn valve ``valve`` (0..9); ``randomize`` selects the random start/target variant."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1.0 / CONTROL_DT)}

    def __init__(self, valve: int = 0, randomize: bool = False, render_mode: str | None = None,
                 width: int = 480, height: int = 480, camera: str = "main",
                 reset_noise_scale: float = 0.0, valve_collision: str = "hull"):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"DClawTurnEnv: render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not (isinstance(reset_noise_scale, (int, float)) and math.isfinite(reset_noise_scale)
                and 0.0 <= reset_noise_scale <= 0.5):
            raise ValueError("DClawTurnEnv: reset_noise_scale must be a number in [0, 0.5] radians, "
                             f"got {reset_noise_scale!r}")
        self.reset_noise_scale = float(reset_noise_scale)
        # build_mjcf validates `valve` and `valve_collision`
        self.model = mujoco.MjModel.from_xml_string(claw.build_mjcf(valve, valve_collision))
        self.valve_collision = valve_collision
        self.valve = int(valve)
        self.randomize = bool(randomize)
        self.render_mode = render_mode
        self._width, self._height, self._camera = width, height, camera
        self.data = mujoco.MjData(self.model)
        finger_joints = [self.model.joint(f"f{k}_j{j}").id for k in range(3) for j in range(3)]
        if list(self.model.jnt_qposadr[finger_joints]) != list(range(NUM_JOINTS)):
            raise RuntimeError("DClawTurnEnv: the model must list the finger joints first")
        self._valve_qpos = int(self.model.jnt_qposadr[self.model.joint("valve_hinge").id])
        self._target_site = self.model.site("target_mark").id
        self._mark_radius = float(np.hypot(*self.model.site_pos[self._target_site][:2]))

        # Views into MjData: reading them costs no copy (the finger joints come first, then the valve).
        self._finger_qpos = self.data.qpos[:NUM_JOINTS]
        self._finger_qvel = self.data.qvel[:NUM_JOINTS]

        ranges = self.model.actuator_ctrlrange.copy()
        self._ctrl_mid = ranges.mean(axis=1)
        self._ctrl_half = (ranges[:, 1] - ranges[:, 0]) / 2.0
        self._ctrl_low, self._ctrl_high = ranges[:, 0].copy(), ranges[:, 1].copy()
        self._max_delta = JOINT_SPEED_LIMIT * CONTROL_DT
        self.reset_pose = np.tile(np.asarray(claw.RESET_POSE), 3)
        self._target_ctrl = self.reset_pose.copy()

        self.action_space = spaces.Box(-1.0, 1.0, shape=(NUM_JOINTS,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float32)

        self.target_angle = FIXED_TARGET
        self._renderer = None

    # ----------------------------------------------------------------------------------------------
    @property
    def valve_angle(self) -> float:
        return float(self.data.qpos[self._valve_qpos])

    def _observation(self) -> np.ndarray:
        angle = self.data.qpos[self._valve_qpos]
        obs = np.empty(OBS_DIM, dtype=np.float32)
        obs[:NUM_JOINTS] = self._finger_qpos
        obs[NUM_JOINTS:2 * NUM_JOINTS] = self._finger_qvel
        obs[18] = math.cos(angle)
        obs[19] = math.sin(angle)
        obs[20] = task.angle_error(self.target_angle, angle)
        return obs

    def state_info(self) -> dict:
        """Angle error, valve and target angle, success and each reward term of the current state."""
        angle = self.valve_angle
        error = task.angle_error(self.target_angle, angle)
        info = task.reward_terms(self._finger_qpos, self._finger_qvel, self.reset_pose, error)
        info["angle_error"] = error
        info["valve_angle"] = angle
        info["target_angle"] = self.target_angle
        info["success"] = info["is_success"] = task.is_success(error)
        return info

    # ----------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode. ``options`` may fix ``start_angle`` and/or ``target_angle`` (radians)."""
        super().reset(seed=seed)
        if self.randomize:
            start = FIXED_START + self.np_random.uniform(-RANDOM_RANGE, RANDOM_RANGE)
            target = FIXED_TARGET + self.np_random.uniform(-RANDOM_RANGE, RANDOM_RANGE)
        else:
            start, target = FIXED_START, FIXED_TARGET
        if options:
            unknown = set(options) - {"start_angle", "target_angle"}
            if unknown:
                raise ValueError(f"DClawTurnEnv.reset: unknown options {sorted(unknown)}")
            start = float(options.get("start_angle", start))
            target = float(options.get("target_angle", target))
            if not (math.isfinite(start) and math.isfinite(target)):
                raise ValueError(f"DClawTurnEnv.reset: angles must be finite, got {start}, {target}")
        self.target_angle = robel_target(target)

        mujoco.mj_resetData(self.model, self.data)
        self._finger_qpos[:] = self.reset_pose
        if self.reset_noise_scale > 0:
            # Drawn after the task's own randomness, so noise 0 leaves every seeded episode unchanged.
            # Fingers only: the fixed task starts exactly pi from its target, where the wrapped angle error
            # flips sign, so noise on the valve would make half the episodes look like the other direction.
            self._finger_qpos[:] += self.np_random.uniform(-self.reset_noise_scale, self.reset_noise_scale,
                                                           NUM_JOINTS)
        self.data.qpos[self._valve_qpos] = start
        # The claw holds the pose it starts in (the noisy one, if any), so the noise is not undone at once.
        np.clip(self._finger_qpos, self._ctrl_low, self._ctrl_high, out=self._target_ctrl)
        self.data.ctrl[:] = self._target_ctrl
        self.model.site_pos[self._target_site, 0] = self._mark_radius * math.cos(self.target_angle)
        self.model.site_pos[self._target_site, 1] = self._mark_radius * math.sin(self.target_angle)
        mujoco.mj_forward(self.model, self.data)
        return self._observation(), self.state_info()

    def set_state(self, finger_qpos, finger_qvel=None, valve_angle: float | None = None):
        """Put the claw (and optionally the valve) into a given state; the fingers' commanded targets
        become ``finger_qpos`` so the pose is held. Returns the observation of that state."""
        qpos = np.asarray(finger_qpos, dtype=np.float64)
        qvel = np.zeros(NUM_JOINTS) if finger_qvel is None else np.asarray(finger_qvel, dtype=np.float64)
        if qpos.shape != (NUM_JOINTS,) or qvel.shape != (NUM_JOINTS,):
            raise ValueError(f"DClawTurnEnv.set_state: finger_qpos and finger_qvel must have shape (9,), "
                             f"got {qpos.shape} and {qvel.shape}")
        if not (np.isfinite(qpos).all() and np.isfinite(qvel).all()):
            raise ValueError("DClawTurnEnv.set_state: state must be finite")
        self._finger_qpos[:] = qpos
        self._finger_qvel[:] = qvel
        if valve_angle is not None:
            self.data.qpos[self._valve_qpos] = float(valve_angle)
        np.clip(qpos, self._ctrl_low, self._ctrl_high, out=self._target_ctrl)
        self.data.ctrl[:] = self._target_ctrl
        mujoco.mj_forward(self.model, self.data)
        return self._observation()

    def step(self, action):
        # np.clip makes a new array: the caller's action stays as it was.
        a = np.clip(checked_action(action, NUM_JOINTS, "DClawTurnEnv"), -1.0, 1.0)
        target = self._ctrl_mid + a * self._ctrl_half
        # The speed bound limits how far the target may lie from where the joint is now (ROBEL's
        # pipeline), then the target is held inside the commanded range (MuJoCo's ctrlrange clamp).
        current = self._finger_qpos
        np.clip(target, current - self._max_delta, current + self._max_delta, out=target)
        np.clip(target, self._ctrl_low, self._ctrl_high, out=self._target_ctrl)
        self.data.ctrl[:] = self._target_ctrl
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)

        info = self.state_info()
        reward = (info["target_dist_cost"] + info["pose_diff_cost"] + info["joint_vel_cost"]
                  + info["bonus_small"] + info["bonus_big"])
        return self._observation(), float(reward), False, False, info

    # ----------------------------------------------------------------------------------------------
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, height=self._height, width=self._width)
        self._renderer.update_scene(self.data, camera=self._camera)
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

