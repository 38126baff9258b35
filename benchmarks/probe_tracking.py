"""Where the grippers are against where they were commanded, at a task's key instants.

Executes two weight vectors of a task on a backend: the search's starting
mean (the demonstrations' prior) and the demonstrations' ProMP conditioned
on the task's targets, whose command passes through every grip target at
its time.  For each arm and each instant it prints the commanded and the
realised tool-centre point relative to the arm's grip target (mm, world
frame), and, on a floating rig, the base's attitude change (mrad) and drift
(mm) since t = 0.  A realised point that departs from its command by the
same few millimetres on every arm while the base turns is the base's
reaction moving the arms' mounts, which a fixed-base model (the kinematic
backend) does not have; a departure on one arm only is tracking lag or a
contact.

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/probe_tracking.py --task space_assembly3 --seed 3
"""

from __future__ import annotations

import argparse

import numpy as np

from dereps.learn import LearnConfig
from dereps.learn.build import build_skill
from dereps.rotations import quat_angle
from dereps.skill import condition_on_task


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="space_assembly3", help="built-in task or TOML file")
    ap.add_argument("--seed", type=int, default=0, help="seed of the demonstrations")
    ap.add_argument("--backend", default="mujoco", help="kinematic or mujoco")
    ap.add_argument("--times", default="0.9,1.3,1.5,1.75,2.2,3.5",
                    help="instants to print, s, comma-separated")
    args = ap.parse_args()
    cfg = LearnConfig.for_task(args.task, backend=args.backend, seed=args.seed, threads=1)
    skill, demo_promp, _, prior = build_skill(cfg)
    task = skill.task
    W = np.vstack([prior.mean[None], condition_on_task(demo_promp, task).mean[None]])  # (2, D)
    cmd = skill.command(W)
    _, ro = skill.evaluate(W)
    grip = {g.arm: np.asarray(g.pos, dtype=float) for g in task.targets if g.label == "grip"}
    times = [float(x) for x in args.times.split(",") if x]
    for k, label in enumerate(("prior mean", "ProMP conditioned on the targets")):
        print(f"{label} (mm from each arm's grip target: commanded -> realised)")
        for tt in times:
            i = int(np.argmin(np.abs(ro.time - tt)))
            ic = int(np.argmin(np.abs(cmd.time - tt)))
            cells = []
            for a in sorted(grip):
                c = (cmd.pos[k, ic, a] - grip[a]) * 1e3
                e = (ro.ee_pos[k, i, a] - grip[a]) * 1e3
                cells.append(f"arm {a} {np.array2string(c, precision=1)} -> {np.array2string(e, precision=1)}")
            base = ""
            if task.rig.floating:
                att = float(quat_angle(ro.base_quat[k, i], ro.base_quat[k, 0])) * 1e3
                drift = np.linalg.norm(ro.base_pos[k, i] - ro.base_pos[k, 0]) * 1e3
                base = f" | base {att:.1f} mrad, {drift:.1f} mm"
            print(f"  t = {ro.time[i]:.2f} s: " + "; ".join(cells) + base)


if __name__ == "__main__":
    main()
