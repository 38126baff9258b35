"""Draw a task's frames (world, arm bases, start TCPs, objects, grasp points, targets).

    python examples/plot_frames.py --task assembly --out docs/frames-assembly.png

Check a cell against its task file before recording demonstrations: the arm
bases (``[[rig.arms]]``) and the objects must stand where they stand in the lab.
"""

from __future__ import annotations

import argparse

from dereps.plots_frames import frames_figure
from dereps.tasks.spec import load_task


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="assembly", help="built-in task or TOML file")
    ap.add_argument("--out", default="frames.png", help="output image (PNG)")
    args = ap.parse_args()
    path = frames_figure(load_task(args.task), args.out)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
