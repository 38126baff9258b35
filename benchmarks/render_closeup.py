"""A close-up render of a finished run's learned skill at one instant, the arms translucent.

    MUJOCO_GL=egl python benchmarks/render_closeup.py runs/retime/assembly-s100 4.4 docs/assembly-docked.png

Executes the run's final mean once on MuJoCo and renders the task's objects at ``TIME``
(s) with :func:`dereps.sim.mujoco.render.render_closeup` (the README's picture of the
docked assembly).
"""

from __future__ import annotations

import argparse
import warnings

from dereps.errors import DerepsWarning
from dereps.run import load_run
from dereps.sim.mujoco.render import render_closeup, save_png


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a run directory of dereps learn")
    ap.add_argument("time", type=float, help="instant of the skill, s")
    ap.add_argument("out", help="PNG file")
    args = ap.parse_args()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DerepsWarning)
        run = load_run(args.run, backend="mujoco")
    ro = run.skill.rollout(run.mean[None])
    save_png(render_closeup(run.skill.backend, ro, args.time, width=800, height=600), args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
