"""The joint trajectory of a TCP pose trajectory, and the Panda limits it violates.

A skill is a TCP pose trajectory of every arm; a robot runs joint
trajectories.  :func:`joint_trajectory` solves the IK of every sample with
the IK the backends use (:meth:`dereps.robots.Rig.ik_trajectory`, warm
started along the trajectory from the arms' initial postures) and
differentiates the solution in time (second-order central differences,
first-order at the ends).  :func:`limit_violations` compares the result with
the joint position, velocity and acceleration limits of the Panda
(:data:`~dereps.robots.panda.Q_MIN`, :data:`~dereps.robots.panda.Q_MAX`,
:data:`~dereps.robots.panda.QD_MAX`, :data:`~dereps.robots.panda.QDD_MAX`).

Finite differences amplify the IK's residual noise: accelerations are
meaningful on a fine grid of a smooth trajectory (a ProMP sampled at 1 kHz),
velocities also on a coarse one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.errors import InvalidInputError
from dereps.robots.panda import N_JOINTS, Q_MAX, Q_MIN, QD_MAX, QDD_MAX

__all__ = ["JointTrajectory", "Violation", "joint_trajectory", "joint_names", "limit_violations"]


def joint_names(arm_names: tuple[str, ...]) -> tuple[str, ...]:
    """``{arm}_panda_joint1`` .. ``{arm}_panda_joint7`` for every arm, in arm order."""
    return tuple(f"{a}_panda_joint{j + 1}" for a in arm_names for j in range(N_JOINTS))


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """Joint trajectories of all arms that follow a TCP pose trajectory.

    Attributes
    ----------
    time : ndarray, shape (N,)
        s, from 0.
    positions, velocities, accelerations : ndarray, shape (N, A, 7)
        rad, rad/s, rad/s^2.
    tcp_pos : ndarray, shape (N, A, 3)
        The TCP positions followed, m, world frame.
    tcp_quat : ndarray, shape (N, A, 4)
        The TCP orientations followed (w, x, y, z), world frame.
    arm_names : tuple of str
    ik_pos_error, ik_rot_error : float
        Largest IK residual over every sample and arm, m and rad.
    """

    time: NDArray[np.float64]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    accelerations: NDArray[np.float64]
    tcp_pos: NDArray[np.float64]
    tcp_quat: NDArray[np.float64]
    arm_names: tuple[str, ...]
    ik_pos_error: float
    ik_rot_error: float

    @property
    def joint_names(self) -> tuple[str, ...]:
        """``{arm}_panda_joint{j}``, arm-major (the order of ``positions.reshape(N, -1)``)."""
        return joint_names(self.arm_names)


def joint_trajectory(rig: Any, time: ArrayLike, pos: ArrayLike, quat: ArrayLike,
                     **ik_options: Any) -> JointTrajectory:
    """IK of a TCP pose trajectory of every arm, with joint velocities and accelerations.

    Parameters
    ----------
    rig : dereps.robots.Rig
    time : array_like, shape (N,)
        s, strictly increasing, N >= 2.
    pos : array_like, shape (N, A, 3)
        TCP positions, m, world frame.
    quat : array_like, shape (N, A, 4)
        TCP orientations (w, x, y, z), world frame.
    **ik_options
        Passed to :meth:`~dereps.robots.Rig.ik_trajectory` (default: the
        backends' defaults).

    Raises
    ------
    InvalidInputError
        Bad shapes, non-increasing time.
    """
    t = np.asarray(time, dtype=float)
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise InvalidInputError("time must have shape (N,) with N >= 2, finite and strictly increasing")
    p = np.asarray(pos, dtype=float)
    q = np.asarray(quat, dtype=float)
    if p.shape[:1] != t.shape or q.shape[:-1] != p.shape[:-1]:
        raise InvalidInputError(f"pos (N, A, 3) and quat (N, A, 4) with N = {t.size} expected, "
                                f"got {p.shape} and {q.shape}")
    ik = rig.ik_trajectory(p[None], q[None], **ik_options)
    qj = ik.q[0]  # (N, A, 7)
    qd = np.gradient(qj, t, axis=0, edge_order=1)
    qdd = np.gradient(qd, t, axis=0, edge_order=1)
    return JointTrajectory(time=t, positions=qj, velocities=qd, accelerations=qdd, tcp_pos=p,
                           tcp_quat=q, arm_names=tuple(rig.arm_names),
                           ik_pos_error=float(np.max(ik.pos_error)),
                           ik_rot_error=float(np.max(ik.rot_error)))


@dataclass(frozen=True)
class Violation:
    """The worst excess of one limit of one joint.

    Attributes
    ----------
    joint : str
        ``{arm}_panda_joint{j}``.
    kind : {"position", "velocity", "acceleration"}
    time : float
        When the excess is largest, s.
    value : float
        The joint's value then (rad, rad/s or rad/s^2).
    limit : float
        The limit it exceeds (the bound on the side it leaves).
    """

    joint: str
    kind: str
    time: float
    value: float
    limit: float

    def __str__(self) -> str:
        unit = {"position": "rad", "velocity": "rad/s", "acceleration": "rad/s^2"}[self.kind]
        limit = f"{self.limit:.4g}" if self.kind == "position" else f"+-{abs(self.limit):.4g}"
        return (f"{self.joint} {self.kind} {self.value:.4g} {unit} at t = {self.time:.3f} s "
                f"(limit {limit} {unit})")


def limit_violations(traj: JointTrajectory, kinds: tuple[str, ...] = ("position", "velocity", "acceleration"),
                     tol: float = 1e-9) -> list[Violation]:
    """Every joint whose position, velocity or acceleration leaves the Panda's limits.

    One :class:`Violation` per (joint, kind): the sample where the excess is
    largest.  ``tol`` (in the units of each limit) absorbs rounding, so a
    joint at its limit is not a violation.
    """
    names = traj.joint_names
    out: list[Violation] = []
    series = {"position": traj.positions, "velocity": traj.velocities, "acceleration": traj.accelerations}
    for kind in kinds:
        x = series[kind].reshape(traj.time.size, -1)  # (N, A * 7)
        A = x.shape[1] // N_JOINTS
        if kind == "position":
            lo, hi = np.tile(Q_MIN, A), np.tile(Q_MAX, A)
        else:
            lim = np.tile(QD_MAX if kind == "velocity" else QDD_MAX, A)
            lo, hi = -lim, lim
        excess = np.maximum(x - hi, lo - x)  # (N, J), > 0 outside
        for j in np.flatnonzero(np.max(excess, axis=0) > tol):
            i = int(np.argmax(excess[:, j]))
            v = float(x[i, j])
            out.append(Violation(names[j], kind, float(traj.time[i]), v,
                                 float(hi[j] if v > hi[j] else lo[j])))
    return out
