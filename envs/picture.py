"""Render all ten valves with the claw into one picture (2 x 5 grid), offscreen and headless.

    python -m drwkv_envs.picture docs/valves.png
"""
from __future__ import annotations

import argparse

from drwkv_envs.dclaw import DClawTurnEnv  # first: picks the headless GL backend before mujoco loads
from drwkv_envs.scripted import gait_action
from drwkv_envs.valves import NUM_VALVES, valve_spec


def render_valves(size: int = 360, camera: str = "main", pose_steps: int = 0):
    """One frame per valve, after ``pose_steps`` steps of the scripted gait (0: the open reset pose)."""
    frames = []
    for valve in range(NUM_VALVES):
        env = DClawTurnEnv(valve=valve, render_mode="rgb_array", width=size, height=size, camera=camera)
        env.reset(seed=0)
        for t in range(pose_steps):
            env.step(gait_action(t))
        frames.append(env.render())
        env.close()
    return frames


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", help="PNG file to write")
    parser.add_argument("--size", type=int, default=360, help="pixels per panel")
    parser.add_argument("--camera", default="main")
    args = parser.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = render_valves(args.size, args.camera)
    fig, axes = plt.subplots(2, 5, figsize=(15, 6.6))
    for valve, (ax, frame) in enumerate(zip(axes.flat, frames)):
        ax.imshow(frame)
        ax.set_title(f"T{valve}: {valve_spec(valve).name}", fontsize=12)
        ax.axis("off")
    fig.suptitle("D'Claw turn-valve tasks T0..T9 (MuJoCo, offscreen)", fontsize=14)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
