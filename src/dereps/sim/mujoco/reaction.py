"""The free-floating base's reaction to the arms, predicted and led.

On a free-floating rig (a spacecraft body with a free joint, zero gravity)
every arm motion turns and shifts the body: with no external force or
torque the generalised momentum of the body's six degrees of freedom stays
at its initial value, zero,

    p_b = M_bb(q) v_b + M_bm(q) qdot_m = 0   =>   v_b = -M_bb^-1 M_bm qdot_m,

with ``M`` the joint-space inertia matrix, ``b`` the free joint's degrees of
freedom and ``m`` the arms' (the generalised Jacobian of a free-flying robot,
Umetani & Yoshida 1989).  :func:`predict_base_motion` integrates it along a
joint trajectory.  The model leaves out contacts and the objects (they are
not coupled to the robot in ``M``), so it describes the motion before a grasp
exactly and a carried light object approximately.

An IK that assumes the body at its initial pose then misses every world-frame
target by the body's displacement.  :func:`lead_base_motion` moves the
targets into the frame of the body at its initial pose, so that the arm
reaches them with the body where the model puts it; iterating IK, prediction
and targets (:meth:`MujocoBackend.execute` with ``reaction_lead`` > 0) is a
fixed point, as the lead changes the joint motion and hence the reaction.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.errors import InvalidInputError
from dereps.rotations import quat_conjugate, quat_multiply, rotate
from dereps.sim.mujoco.scene import SceneLayout

__all__ = ["lead_base_motion", "predict_base_motion"]


def predict_base_motion(
    model: mujoco.MjModel,
    layout: SceneLayout,
    state0: ArrayLike,
    time: ArrayLike,
    q_asset: ArrayLike,
    substeps: int = 4,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pose of the free-floating base along joint trajectories, at zero momentum.

    Parameters
    ----------
    model : mujoco.MjModel
        A model with a free-floating base (``layout.floating``).
    layout : dereps.sim.mujoco.scene.SceneLayout
        Addresses of the base's and the arms' coordinates in ``model``.
    state0 : array_like, shape (K, nstate)
        FULLPHYSICS initial states (base at rest at its initial pose).
    time : array_like, shape (G,)
        Command instants, s, increasing.
    q_asset : array_like, shape (K, G, A, J)
        Arm joint angles at ``time`` in the asset's convention, rad; linear
        in between.
    substeps : int
        Integration steps per command interval (midpoint rule).

    Raises
    ------
    InvalidInputError
        A fixed base, or shapes of ``state0``, ``time`` and ``q_asset`` that
        do not agree.

    Returns
    -------
    base_pos : ndarray, shape (K, G, 3)
        Position of the base body, m, world frame.
    base_quat : ndarray, shape (K, G, 4)
        Orientation of the base body (w, x, y, z), world frame.
    """
    L = layout
    if not L.floating:
        raise InvalidInputError("predict_base_motion needs a free-floating base (layout.floating)")
    t = np.asarray(time, dtype=float)
    qa = np.asarray(q_asset, dtype=float)
    states = np.atleast_2d(np.asarray(state0, dtype=float))
    A = L.n_arms
    if t.ndim != 1 or t.size < 2 or not np.all(np.diff(t) > 0):
        raise InvalidInputError(f"time must be increasing, shape (G,) with G >= 2, got {t.shape}")
    J = L.max_joints
    if qa.shape != (states.shape[0], t.size, A, J) or not np.all(np.isfinite(qa[..., L.joint_mask])):
        raise InvalidInputError(f"q_asset must be finite with shape (K, G, A, J) = "
                                f"({states.shape[0]}, {t.size}, {A}, {J}), got {qa.shape}")
    if not (isinstance(substeps, int | np.integer) and substeps >= 1):
        raise InvalidInputError(f"substeps must be a positive integer, got {substeps!r}")
    K, G = qa.shape[:2]
    d = mujoco.MjData(model)
    M = np.zeros((model.nv, model.nv))
    bd = np.arange(L.base_dof, L.base_dof + 6)
    mask = L.joint_mask  # (A, J): the padding of an arm with fewer joints is ignored
    ad = np.asarray(L.arm_dof)[mask]
    aq = np.asarray(L.arm_qpos)[mask]
    sl = slice(L.base_qpos, L.base_qpos + 7)
    pos = np.empty((K, G, 3))
    quat = np.empty((K, G, 4))
    qvel = np.zeros(model.nv)
    for k in range(K):
        mujoco.mj_setState(model, d, states[k], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        pos[k, 0], quat[k, 0] = d.qpos[sl][:3], d.qpos[sl][3:]
        for g in range(G - 1):
            h = t[g + 1] - t[g]
            qd = ((qa[k, g + 1] - qa[k, g]) / h)[mask]  # (n,) rad/s, constant on the interval
            for s in range(substeps):
                d.qpos[aq] = (qa[k, g] + (qa[k, g + 1] - qa[k, g]) * (s + 0.5) / substeps)[mask]
                mujoco.mj_kinematics(model, d)
                mujoco.mj_comPos(model, d)
                mujoco.mj_crb(model, d)
                mujoco.mj_fullM(model, d, M)
                qvel[bd] = -np.linalg.solve(M[np.ix_(bd, bd)], M[np.ix_(bd, ad)] @ qd)  # p_b = 0
                mujoco.mj_integratePos(model, d.qpos, qvel, h / substeps)
            pos[k, g + 1], quat[k, g + 1] = d.qpos[sl][:3], d.qpos[sl][3:]
    return pos, quat


def lead_base_motion(
    pos: ArrayLike,
    quat: ArrayLike,
    base_pos: ArrayLike,
    base_quat: ArrayLike,
    base_pos0: ArrayLike,
    base_quat0: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World-frame TCP targets expressed for a base at its initial pose.

    With the base at ``(p, R)`` instead of ``(p0, R0)``, a TCP pose ``(x, Q)``
    computed for the initial base lands at ``p + R R0^T (x - p0)``; the
    target ``x_w`` is reached from ``x = p0 + R0 R^T (x_w - p)`` and
    ``Q = R0 R^T Q_w``.

    Parameters
    ----------
    pos : array_like, shape (K, G, A, 3)
        Target TCP positions, m, world frame.
    quat : array_like, shape (K, G, A, 4)
        Target TCP orientations (w, x, y, z), world frame.
    base_pos, base_quat : array_like, shape (K, G, 3) / (K, G, 4)
        Predicted base pose (:func:`predict_base_motion`).
    base_pos0, base_quat0 : array_like, shape (3,) / (4,)
        The base's initial pose, the one the IK assumes.

    Returns
    -------
    pos0 : ndarray, shape (K, G, A, 3)
    quat0 : ndarray, shape (K, G, A, 4)
    """
    bq = np.asarray(base_quat, dtype=float)
    lead = quat_multiply(np.asarray(base_quat0, dtype=float), quat_conjugate(bq))  # R0 R^T, (K, G, 4)
    x = np.asarray(pos, dtype=float) - np.asarray(base_pos, dtype=float)[:, :, None, :]
    pos0 = np.asarray(base_pos0, dtype=float) + rotate(lead[:, :, None, :], x)
    quat0 = quat_multiply(lead[:, :, None, :], np.asarray(quat, dtype=float))
    return pos0, quat0
