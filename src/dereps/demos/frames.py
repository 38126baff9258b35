"""The frames of demonstrations: world or each arm's base, and whether they fit the task.

A task is written in one world frame: its objects, grasp points and targets,
and the rig's arm bases (``[[rig.arms]]``, or the layout's defaults) are
given in it.  A Franka records each arm's TCP in that arm's own base frame
(``O_T_EE``); :func:`to_world` moves such recordings into the world frame
with the rig's arm base poses (``[demonstrations] frame = "base"``).

:func:`key_warnings` catches demonstrations that do not fit their task
(another task's demonstrations, or the wrong frame): where the
demonstrations' mean TCP is, at each grasp and target instant, compared with
the grasp point or target the task puts there.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dereps.demos.demonstration import Demonstration
from dereps.rotations import quat_multiply, rotate

__all__ = ["to_world", "key_points", "key_warnings"]


def to_world(demos: Sequence[Demonstration], rig: Any) -> tuple[Demonstration, ...]:
    """Demonstrations recorded in each arm's base frame, in the world frame.

    Parameters
    ----------
    demos : sequence of Demonstration
        Poses ``(T, A, 7)`` of arm ``a`` in arm ``a``'s base frame (m, w x y z).
    rig : Rig
        Its :meth:`~dereps.robots.Rig.arm_base_world` gives each base's world
        pose (the base body at its initial pose).

    Returns
    -------
    tuple of Demonstration
        The same samples in the world frame: ``p_w = R_a p + t_a``,
        ``q_w = q_a q``.
    """
    base_pos, base_quat = rig.arm_base_world()  # (A, 3), (A, 4)
    out = []
    for d in demos:
        p = d.poses[..., :3]
        q = d.poses[..., 3:]
        pw = rotate(base_quat, p) + base_pos
        qw = quat_multiply(base_quat, q)
        out.append(Demonstration.from_arrays(d.time, np.concatenate([pw, qw], axis=-1)))
    return tuple(out)


def key_points(task: Any) -> list[tuple[str, int, float, NDArray[np.float64]]]:
    """The task's key points: ``(what, arm, time s, world position (3,) m)``.

    Every target (``"target grip"``, ...) and every grasp point (on its
    object at the object's initial pose: ``"grasp of board"``).
    """
    objects = {o.name: o for o in task.scene.objects}
    out: list[tuple[str, int, float, NDArray[np.float64]]] = []
    for tp in task.targets:
        out.append((f"target {tp.label}", int(tp.arm), float(tp.time), np.asarray(tp.pos, float)))
    for g in task.scene.grasps:
        o = objects[g.obj]
        pos = np.asarray(o.pos, float) + rotate(np.asarray(o.quat, float), np.asarray(g.point, float))
        out.append((f"grasp of {g.obj}", int(g.arm), float(g.time), pos))
    return out


def key_warnings(task: Any, demos: Sequence[Demonstration], max_distance: float) -> list[str]:
    """Where the demonstrations' mean TCP is far from a grasp point or target at its instant.

    Each demonstration is put on the task's time axis by its phase (first to
    last sample onto ``[0, task.duration]``, as the ProMP does); the mean of
    the demonstrations' TCP positions at a key instant is compared with the
    key point.

    Parameters
    ----------
    task : TaskSpec
    demos : sequence of Demonstration
        In the world frame, already timed (:func:`dereps.demos.timing.apply_timing`).
    max_distance : float
        Distance above which a key point is reported, m.

    Returns
    -------
    list of str
        One message naming the arm, the instant, the key point and the
        distance for every key point farther than ``max_distance`` (empty:
        the demonstrations fit the task).
    """
    out = []
    seen: list[tuple[int, float, NDArray[np.float64]]] = []
    for what, arm, t, pos in key_points(task):
        if arm >= demos[0].n_arms or any(
                a == arm and abs(s - t) < 1e-9 and np.linalg.norm(p - pos) < 1e-3
                for a, s, p in seen):
            continue  # a grasp point at its grip target: reported once
        seen.append((arm, t, pos))
        at = []
        for d in demos:
            z = (d.time - d.time[0]) / (d.time[-1] - d.time[0]) * task.duration
            at.append([np.interp(t, z, d.poses[:, arm, i]) for i in range(3)])
        dist = float(np.linalg.norm(np.mean(at, axis=0) - pos))
        if dist > max_distance:
            out.append(
                f"the demonstrations' mean TCP of arm {arm} at t = {t:.3g} s is {dist:.3g} m from "
                f"the task's {what} ({np.round(pos, 3).tolist()} m; more than "
                f"[demonstrations] max_key_distance = {max_distance:g} m): demonstrations of "
                "another task, or in another frame ([demonstrations] frame = \"world\" | \"base\")?"
            )
    return out
