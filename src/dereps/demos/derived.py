"""Key poses of a synthetic demonstrator derived from an assembly task's own points.

A task file's ``[demonstrator]`` table writes the key poses of the synthetic
demonstrator by hand (``src/dereps/tasks/assembly.toml``).  A file without one
(``examples/my_task.toml``: its demonstrations are meant to be recorded) still
says where every arm must be and when: its grip target at ``t1`` and its dock
target at ``t2``.  :func:`derived_demonstrator` turns those into key poses, so
that ``dereps demos`` can make stand-in demonstrations to try the pipeline
before recordings exist.  The keys of arm ``a``, with ``t0 = 0`` and the
task's duration ``T``:

============  ==========================  =====================================
time, s       position                    what
============  ==========================  =====================================
0             the rig's start TCP         start posture (``[rig] q_init``)
0.6 t1        grip + 8 cm up              above the part
t1 (hold)     grip target                 the gripper closes
t1 + 0.3 d    grip + 8 cm up              lift (``d = t2 - t1``)
t1 + 0.75 d   dock + 5 cm away            aligned, away from the other arms'
                                          dock points
t2 (hold)     dock target                 docked
============  ==========================  =====================================

with holds of ``0.1 d`` at ``t1`` and ``0.8 (T - t2)`` at ``t2``.  Every key
keeps the arm's start orientation: the derivation knows the points, not how
a gripper must turn to hold a part, so the demonstrations suit the kinematic
backend (contact-free) and are a starting point on MuJoCo, where recorded
demonstrations or hand-written ``[demonstrator]`` keys should say how each part
is held.  The demonstrator's variability is the library's default
(:class:`~dereps.demos.demonstrator.DemonstratorConfig`'s defaults).
The task is read, not imported (this floor lies below :mod:`dereps.tasks`):
its ``kind``, ``name``, ``duration``, ``targets`` and ``rig``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dereps.demos.demonstrator import DemonstratorSpec, KeyPose
from dereps.errors import TaskFileError

__all__ = ["derived_demonstrator", "demonstrator_for"]

#: Height of the approach and lift keys above the grip target, m.
APPROACH_HEIGHT = 0.08
#: Distance of the aligned key from the dock target, m.
ALIGN_DISTANCE = 0.05


def derived_demonstrator(task: Any) -> DemonstratorSpec:
    """The key poses of ``task``'s grip and dock targets (see the module docstring).

    Parameters
    ----------
    task : dereps.tasks.spec.TaskSpec
        An assembly task with one ``"grip"`` and one ``"dock"`` target per
        arm, every arm's grips at one time ``t1`` and docks at one ``t2``,
        ``0 < t1 < t2 < duration``.

    Returns
    -------
    DemonstratorSpec
        Six keys of all ``A`` arms: pos (A, 3) m and quat (A, 4), world frame.

    Raises
    ------
    TaskFileError
        The task is not such an assembly (the message says what is missing
        and that a ``[demonstrator]`` table or ``--demos`` is the way then).
    """
    A = task.rig.n_arms

    def fail(why: str) -> TaskFileError:
        return TaskFileError(
            f"{task.name}: has no [demonstrator] table and its key poses cannot be derived: {why}; "
            "write [demonstrator] keys (docs/demonstrations.md) or give recorded demonstrations (--demos)")

    if task.kind != "assembly":
        raise fail(f"derived key poses are for kind 'assembly', this task is {task.kind!r}")
    points: dict[str, list] = {"grip": [None] * A, "dock": [None] * A}
    for p in task.targets:
        if p.label not in points:
            raise fail(f"target label {p.label!r}; valid labels are: grip, dock")
        if points[p.label][p.arm] is not None:
            raise fail(f"arm {p.arm} has more than one {p.label!r} target")
        points[p.label][p.arm] = p
    for label, per_arm in points.items():
        missing = [a for a, p in enumerate(per_arm) if p is None]
        if missing:
            raise fail(f"no {label!r} target for arm(s) {', '.join(map(str, missing))}")
    t1s = {p.time for p in points["grip"]}
    t2s = {p.time for p in points["dock"]}
    if len(t1s) != 1 or len(t2s) != 1:
        raise fail("the arms' grip targets (and their dock targets) must share one time")
    t1, t2, T = t1s.pop(), t2s.pop(), float(task.duration)
    if not 0.0 < t1 < t2 < T:
        raise fail(f"need 0 < t1 < t2 < duration, got t1 = {t1:g} s, t2 = {t2:g} s, "
                   f"duration = {T:g} s")
    grip = np.array([p.pos for p in points["grip"]], dtype=np.float64)  # (A, 3)
    dock = np.array([p.pos for p in points["dock"]], dtype=np.float64)  # (A, 3)
    start_pos, start_quat = task.rig.build().initial_tcp()  # (A, 3), (A, 4)
    up = np.array([0.0, 0.0, APPROACH_HEIGHT])
    away = np.zeros_like(dock)
    for a in range(A):
        others = np.delete(dock, a, axis=0).mean(axis=0) if A > 1 else start_pos[a]
        v = dock[a] - others
        n = float(np.linalg.norm(v))
        away[a] = v / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
    d = t2 - t1
    rows = ((0.0, start_pos, 0.0), (0.6 * t1, grip + up, 0.0), (t1, grip, 0.1 * d),
            (t1 + 0.3 * d, grip + up, 0.0), (t1 + 0.75 * d, dock + ALIGN_DISTANCE * away, 0.0),
            (t2, dock, 0.8 * (T - t2)))
    return DemonstratorSpec(tuple(KeyPose(time=t, pos=pos, quat=start_quat, hold=hold)
                                  for t, pos, hold in rows))


def demonstrator_for(task: Any) -> tuple[DemonstratorSpec, bool]:
    """The task's ``[demonstrator]``, else :func:`derived_demonstrator`; and whether it was derived."""
    if task.demonstrator is not None:
        return task.demonstrator, False
    return derived_demonstrator(task), True
