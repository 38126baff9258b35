"""Where a learned assembly's parts went: their relative position along the mating axis over time.

Rolls a finished run's mean out once on its backend and prints, for every
mated part, its position relative to the first part (in the first part's
frame, minus the mated offset: 0 is the docked pose) split into the axial
(insertion) error, + deeper than docked, and the lateral one, from the
last grasp to the end; then the signed errors at t2.  A peg that stops at
the same depth over the last samples while its command still pushes rests
against the slot's bottom: with the built-in assemblies' 1 mm gap, an
axial error of about +1 mm and a little more (the contact's penetration).

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/probe_insertion.py RUN_DIR [--every 0.1]
"""

from __future__ import annotations

import argparse

import numpy as np

from dereps.rotations import quat_conjugate, rotate
from dereps.run import load_run
from dereps.tasks.reward import _mating_pairs, interp_at, part_errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="run directory written by dereps learn (an assembly task with a [mating] axis)")
    ap.add_argument("--every", type=float, default=0.1, help="print every this many seconds (default 0.1)")
    args = ap.parse_args()
    run = load_run(args.run)
    task = run.skill.task
    if task.mating_axis is None:
        raise SystemExit(f"task {task.name!r} has no [mating] axis")
    ev, ro = run.skill.evaluate(run.mean[None])
    err, ang = part_errors(task, ro)  # (1, P-1, 3) m, (1, P-1) rad at t2
    axis = np.asarray(task.mating_axis, dtype=float)
    mated = [p.name for p in _mating_pairs(task)]  # the order part_errors uses
    first, others = mated[0], mated[1:]
    i1 = ro.object_index(first)
    t2 = max(p.time for p in task.targets if p.label == "dock")
    t_from = max(g.time for g in task.scene.grasps)
    series = []
    for j, name in enumerate(others):
        i = ro.object_index(name)
        rel = rotate(quat_conjugate(ro.object_quat[0, :, i1]), ro.object_pos[0, :, i] - ro.object_pos[0, :, i1])
        offset = interp_at(ro.time, rel[None], t2)[0] - err[0, j]  # the mated offset part_errors uses
        series.append(rel - offset)                                  # (G, 3): 0 is the docked pose
    print(f"{'t (s)':>6} " + " ".join(f"{name + ' axial / lateral (mm)':>34}" for name in others))
    last = -np.inf
    for g, t in enumerate(ro.time):
        if t < t_from or t - last < args.every - 1e-9:
            continue
        last = t
        cols = []
        for e in series:
            a = float(e[g] @ axis)
            cols.append(f"{a * 1e3:+16.2f} / {np.linalg.norm(e[g] - a * axis) * 1e3:<15.2f}")
        print(f"{t:6.2f} " + " ".join(cols))
    ax = err[0] @ axis
    print("at t2: axial (m, + deeper than docked)", np.round(ax, 6).tolist(),
          "lateral (m)", np.round(np.linalg.norm(err[0] - ax[:, None] * axis, axis=-1), 6).tolist(),
          "angle (rad)", np.round(ang[0], 5).tolist(), "success", bool(ev.success[0]))


if __name__ == "__main__":
    main()
