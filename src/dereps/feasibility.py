"""Can a robot follow a skill: its TCP poses at any time, and the joint speeds they need.

A skill's ProMP is a continuous function of the phase, so its poses can be
sampled at any rate (:func:`skill_poses`, the reproduction of
:meth:`dereps.skill.Skill.command` at other times).  :func:`speed_warnings`
solves the IK of the demonstrations' mean and of the skill conditioned on
the task's targets and names every joint that would move faster than the
Panda can (:mod:`dereps.robots.joint_trajectory`): a backend lags behind
such a command, and a real robot refuses it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from dereps.robots.joint_trajectory import joint_trajectory, limit_violations

__all__ = ["uniform_times", "skill_poses", "speed_warnings", "SPEED_CHECK_RATE"]

#: Sample rate of the joint speed check of :func:`speed_warnings`, Hz.
SPEED_CHECK_RATE = 100.0


def uniform_times(duration: float, rate: float) -> NDArray[np.float64]:
    """``0, 1/rate, 2/rate, ...`` up to ``duration`` (s), which is always the last sample."""
    n = int(np.floor(duration * rate + 1e-9))
    t = np.arange(n + 1) / rate
    if t[-1] < duration - 1e-9:
        t = np.append(t, duration)
    return t


def skill_poses(skill: Any, weights: NDArray[np.float64],
                time: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """TCP poses of weight vectors ``(K, D)`` at times ``(N,)`` s in ``[0, duration]``.

    The same reproduction as :meth:`dereps.skill.Skill.command` (which
    evaluates it on the task's grid): ``pos (K, N, A, 3)`` m, ``quat (K, N, A, 4)``.
    """
    from dereps.layout import dofs_to_poses

    T = skill.task.duration
    dofs, _ = skill.promp.trajectories(np.atleast_2d(weights), np.asarray(time) / T, T)
    return dofs_to_poses(dofs)


def speed_warnings(skill: Any, demo_promp: Any) -> list[str]:
    """Joints the demonstrations' mean or the conditioned skill would move faster than the Panda can.

    Both trajectories (the demonstrations' ProMP mean, and that ProMP
    conditioned on the task's targets, :func:`dereps.skill.condition_on_task`)
    are sampled at :data:`SPEED_CHECK_RATE` on the task's duration and
    solved by the backends' IK; every joint whose speed exceeds ``QD_MAX``
    is named with its largest speed, when, and the limit.  A backend
    executing such a command lags behind it (the kinematic backend
    rate-limits the joints), so the skill has to make up the lag.

    Returns
    -------
    list of str
        One message per trajectory that is too fast (empty: both are within the limits).
    """
    from dereps.skill import condition_on_task

    cond = condition_on_task(demo_promp, skill.task)
    t = uniform_times(skill.task.duration, SPEED_CHECK_RATE)
    pos, quat = skill_poses(skill, np.array([demo_promp.mean, cond.mean]), t)
    out = []
    for k, what in enumerate(("the demonstrations' mean", "the skill conditioned on the targets")):
        tr = joint_trajectory(skill.backend.rig, t, pos[k], quat[k])
        fast = limit_violations(tr, kinds=("velocity",))
        if fast:
            joints = ", ".join(f"{v.joint} {abs(v.value):.3g} rad/s at t = {v.time:.2f} s "
                               f"(limit {abs(v.limit):.4g} rad/s)" for v in fast)
            out.append(f"{what} is too fast for the robot: {joints}; the robot will lag behind "
                       "it (slower demonstrations or a longer task.duration help)")
    return out
