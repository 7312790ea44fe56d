"""Render all ten valves with the claw into one picture, offscreen and headless.

Each valve gets two panels: the ``main`` camera's view and a view from straight above with the mount
hidden, which shows the finger placement (FF at 60 degrees, MF at 300, TH at 180; +x to the right) and
the valve's orientation at angle 0. The valves are drawn with their collision shapes (``valve_collision``,
default "hull", the benchmark's).

    python -m drwkv_envs.picture docs/valves.png
"""
from __future__ import annotations

import argparse

from drwkv_envs.dclaw import DClawTurnEnv  # first: picks the headless GL backend before mujoco loads
from drwkv_envs.scripted import gait_action
from drwkv_envs.valves import NUM_VALVES, VALVE_COLLISIONS, valve_spec


def render_valves(size: int = 360, camera: str = "main", pose_steps: int = 0, valve_collision: str = "hull",
                  hide_mount: bool = False):
    """One frame per valve, after ``pose_steps`` steps of the scripted gait (0: the open reset pose)."""
    frames = []
    for valve in range(NUM_VALVES):
        env = DClawTurnEnv(valve=valve, render_mode="rgb_array", width=size, height=size, camera=camera,
                           valve_collision=valve_collision)
        if hide_mount:
            env.model.geom_rgba[env.model.geom("mount").id, 3] = 0.0
        env.reset(seed=0)
        for t in range(pose_steps):
            env.step(gait_action(t))
        frames.append(env.render())
        env.close()
    return frames


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", help="PNG file to write")
    parser.add_argument("--size", type=int, default=300, help="pixels per panel")
    parser.add_argument("--valve-collision", default="hull", choices=VALVE_COLLISIONS)
    args = parser.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    views = render_valves(args.size, "main", valve_collision=args.valve_collision)
    tops = render_valves(args.size, "top", valve_collision=args.valve_collision, hide_mount=True)
    fig, axes = plt.subplots(4, 5, figsize=(15, 12.6))
    for valve in range(NUM_VALVES):
        row, col = 2 * (valve // 5), valve % 5
        axes[row, col].imshow(views[valve])
        axes[row, col].set_title(f"T{valve}: {valve_spec(valve).name}", fontsize=12)
        axes[row + 1, col].imshow(tops[valve])
        axes[row + 1, col].set_title(f"T{valve} from above", fontsize=10)
    for ax in axes.flat:
        ax.axis("off")
    fig.suptitle(f"D'Claw turn-valve tasks T0..T9, v1 (MuJoCo, offscreen; valve collision shapes "
                 f"\"{args.valve_collision}\"). From above: FF at 60 deg, MF at 300, TH at 180, +x right",
                 fontsize=13)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
