"""A serial arm read from its MuJoCo model: the chain, forward kinematics, Jacobian and IK.

An :class:`ArmModel` is the kinematic chain of one arm: ``n`` revolute
joints, each with the fixed transform that leads to it from the previous
joint's frame (or from the arm's base) and its rotation axis, and the fixed
transform of the end-effector frame after the last joint.  It is read from
a MuJoCo model (:meth:`ArmModel.from_mjcf`: an MJCF or URDF file, an
``MjSpec`` or a compiled ``MjModel``) and, once built, needs neither MuJoCo
nor the model: FK, Jacobian and IK are numpy, vectorised over any leading
dimensions.

Chain
-----
MuJoCo places a body in its parent by ``body_pos``/``body_quat`` and turns
it about each of its hinge joints, in order, by ``qpos - qpos0`` about the
joint's axis through the joint's anchor (``jnt_pos``, body frame).  With
``Trans``/``Rot`` the elementary transforms, the pose of the end-effector
frame in the base frame is therefore::

    T_ee(q) = F_1 Rot(a_1, q_1 - r_1) F_2 Rot(a_2, q_2 - r_2) ... F_n Rot(a_n, q_n - r_n) F_ee

with ``F_i = Trans(-anchor_{i-1}) B ... B Trans(anchor_i)`` the fixed transform
from joint ``i - 1``'s rotated frame to joint ``i``'s anchor (the product
of the body transforms ``B`` between them; joint-less bodies fold into it),
``a_i`` the unit axis, ``r_i`` the joint's reference angle (MJCF ``ref``,
MuJoCo's ``qpos0``) and ``F_ee = Trans(-anchor_n) B ... S O`` the end
effector: the site's (or body's) pose ``S`` times an optional TCP offset
``O``.  Joint angles ``q`` are MuJoCo's ``qpos`` of the chain's joints
(the model's own zero; for the Panda asset of :mod:`dereps.sim.mujoco.scene`
that is the asset zero, see ``official_to_asset``).

The base frame is the frame of the body the chain hangs from
(``base_body``), *after* that body's own joints: whatever moves it (a
mobile base, a torso lift) is outside the chain.  Positions are in metres,
angles in radians, quaternions (w, x, y, z) as everywhere in dereps
(:mod:`dereps.rotations`), Jacobians with the linear rows first, in the
base frame's axes.

Limits
------
The position range of each joint is its MJCF ``range`` (a joint without
one gets ``unlimited_range``).  An MJCF holds no speed, acceleration or
jerk limits, so they are required arguments of :meth:`ArmModel.from_mjcf`
(or a complete :class:`~dereps.robots.joint_limits.JointLimits` is given):
they decide whether a skill is one the real arm runs, and a generic guess
would make that check say yes or no for the wrong robot.

IK
--
:meth:`ArmModel.ik` is the damped-least-squares algorithm of
:func:`dereps.robots.panda.ik_trajectory` (same options, defaults, trust
region, Sugihara damping, joint-limit clamping and warm starts) on this
chain: for a redundant arm (``n > 6``) with the same null-space posture
term, for ``n <= 6`` without one.  With numba installed (the ``fast``
extra) a compiled twin of the loop runs (:mod:`dereps.robots._chain_numba`,
as the Panda's); ``DEREPS_NUMBA=0`` runs the numpy reference.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.compiled import numba_enabled
from dereps.errors import BackendError, ConfigError, InvalidInputError, UnknownNameError
from dereps.robots.dls_ik import dls_ik_rows, schedule_thresholds
from dereps.robots.joint_limits import JointLimits
from dereps.robots.panda import IKResult, _positive
from dereps.rotations import matrix_to_quat, quat_to_matrix

__all__ = ["ArmModel", "UNLIMITED_RANGE"]

#: Position range, rad, given to a joint whose model has no ``range`` (a continuous
#: joint): one full turn either way, so that a solution never has to wrap.
UNLIMITED_RANGE = (-2.0 * np.pi, 2.0 * np.pi)

_CHUNK = 2048  # rows per chunk of the FK of large batches


# --------------------------------------------------------------------------- small helpers


def _frozen(a: ArrayLike, shape: tuple[int, ...], name: str) -> NDArray[np.float64]:
    """``a`` as a read-only float array of ``shape``; ConfigError otherwise."""
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be numeric, got {a!r}") from exc
    if arr.shape != shape:
        raise ConfigError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} has non-finite entries")
    arr.setflags(write=False)
    return arr


def _unit_quats(a: ArrayLike, shape: tuple[int, ...], name: str) -> NDArray[np.float64]:
    """Normalised quaternions of ``shape`` (..., 4); ConfigError for (near-)zero ones."""
    arr = np.array(_frozen(a, shape, name))
    norm = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(norm < 1e-9):
        raise ConfigError(f"{name} has (near-)zero quaternions")
    arr /= norm
    arr.setflags(write=False)
    return arr


def _skew(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cross-product matrices of vectors (..., 3) -> (..., 3, 3)."""
    K = np.zeros(a.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -a[..., 2], a[..., 1]
    K[..., 1, 0], K[..., 1, 2] = a[..., 2], -a[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -a[..., 1], a[..., 0]
    return K


def _apply_tcp(p_ee: NDArray, R_ee: NDArray, tcp_offset: Any) -> tuple[NDArray, NDArray]:
    """End-effector position and rotation moved by ``tcp_offset = (pos, quat)`` in their frame."""
    try:
        t_pos, t_quat = tcp_offset
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"tcp_offset must be (pos, quat), got {tcp_offset!r}") from exc
    t_pos = _frozen(t_pos, (3,), "tcp_offset position")
    t_R = quat_to_matrix(_unit_quats(t_quat, (4,), "tcp_offset quaternion"))
    return p_ee + R_ee @ t_pos, R_ee @ t_R


def _make_limits(name: str, q_min: NDArray, q_max: NDArray, qd: Any, qdd: Any,
                 qddd: Any) -> JointLimits:
    """JointLimits of ``n`` joints (scalars broadcast), ConfigError when invalid."""
    n = q_min.size
    rates = []
    for label, v in (("qd_max", qd), ("qdd_max", qdd), ("qddd_max", qddd)):
        if v is None:
            raise ConfigError(
                f"{label} is required: an MJCF has no speed, acceleration or jerk limits; "
                f"give the arm's datasheet values (a number or {n} numbers) or a JointLimits"
            )
        try:
            arr = np.broadcast_to(np.asarray(v, dtype=float), (n,))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{label} must be a number or {n} numbers, got {v!r}") from exc
        rates.append(arr)
    return JointLimits(name=name, q_min=q_min, q_max=q_max, qd_max=rates[0], qdd_max=rates[1],
                       qddd_max=rates[2])


# --------------------------------------------------------------------------- the model


@dataclass(frozen=True, eq=False)
class ArmModel:
    """The kinematic chain of a serial arm of ``n`` revolute joints.

    Built by :meth:`from_mjcf` from a MuJoCo model, or directly from the
    fixed transforms (see the module docstring for the chain's formula).

    Attributes
    ----------
    name : str
        The arm's name (also its limits' name).
    joint_names : tuple of str, length n
        The chain's joints in the model, base to tip.
    base_body : str
        The model body whose frame is the base frame.
    ee_frame : str
        The model site (or body) of the end effector.
    joint_pos : ndarray, shape (n, 3)
        Translation of joint ``i``'s anchor in the previous joint's rotated
        frame (the base frame for ``i = 0``), m.
    joint_quat : ndarray, shape (n, 4)
        Rotation of joint ``i``'s frame in that frame, unit (w, x, y, z).
    joint_axis : ndarray, shape (n, 3)
        Joint ``i``'s unit rotation axis in its own frame.
    joint_ref : ndarray, shape (n,)
        Joint angle at which the joint's rotation is the identity (MuJoCo's
        ``qpos0``, MJCF ``ref``), rad.
    ee_pos : ndarray, shape (3,)
        Translation of the end-effector frame in the last joint's rotated
        frame, m (includes the TCP offset).
    ee_quat : ndarray, shape (4,)
        Its rotation, unit (w, x, y, z).
    limits : JointLimits
        Joint position range (rad) and speed, acceleration and jerk limits,
        ``n`` joints each.
    source : str or None
        The MJCF or URDF file the chain was read from (None: built from an
        ``MjSpec``, an ``MjModel`` or the transforms).  The MuJoCo scene
        builds the arm from it (:mod:`dereps.sim.mujoco.model_arm`).

    Raises
    ------
    ConfigError
        Inconsistent shapes, non-finite values, zero axes or quaternions,
        limits of another number of joints, no joints.
    """

    name: str
    joint_names: tuple[str, ...]
    base_body: str
    ee_frame: str
    joint_pos: NDArray[np.float64]
    joint_quat: NDArray[np.float64]
    joint_axis: NDArray[np.float64]
    joint_ref: NDArray[np.float64]
    ee_pos: NDArray[np.float64]
    ee_quat: NDArray[np.float64]
    limits: JointLimits
    source: str | None = None
    # derived: per joint the rotation F_R, F_R K and F_R K^2 (Rodrigues), the EE rotation
    _B: NDArray[np.float64] = field(init=False, repr=False)
    _ee_R: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"an arm model needs a name, got {self.name!r}")
        names = tuple(self.joint_names)
        n = len(names)
        if n == 0:
            raise ConfigError(f"arm {self.name!r} has no joints")
        if len(set(names)) != n:
            raise ConfigError(f"arm {self.name!r} lists a joint twice: {list(names)}")
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "joint_pos", _frozen(self.joint_pos, (n, 3), "joint_pos"))
        object.__setattr__(self, "joint_quat", _unit_quats(self.joint_quat, (n, 4), "joint_quat"))
        axis = np.array(_frozen(self.joint_axis, (n, 3), "joint_axis"))
        norm = np.linalg.norm(axis, axis=-1, keepdims=True)
        if np.any(norm < 1e-9):
            raise ConfigError(f"arm {self.name!r}: joint_axis has zero axes")
        axis /= norm
        axis.setflags(write=False)
        object.__setattr__(self, "joint_axis", axis)
        object.__setattr__(self, "joint_ref", _frozen(self.joint_ref, (n,), "joint_ref"))
        object.__setattr__(self, "ee_pos", _frozen(self.ee_pos, (3,), "ee_pos"))
        object.__setattr__(self, "ee_quat", _unit_quats(self.ee_quat, (4,), "ee_quat"))
        if self.source is not None and not isinstance(self.source, str):
            raise ConfigError(f"arm {self.name!r}: source must be a file path or None, got "
                              f"{type(self.source).__name__}")
        if not isinstance(self.limits, JointLimits) or self.limits.q_min.shape != (n,):
            got = getattr(getattr(self.limits, "q_min", None), "shape", type(self.limits).__name__)
            raise ConfigError(f"arm {self.name!r} needs JointLimits of {n} joints, got {got}")
        R = quat_to_matrix(self.joint_quat)  # (n, 3, 3)
        K = _skew(self.joint_axis)
        B = np.concatenate([R, R @ K, R @ K @ K], axis=2)  # (n, 3, 9): [F_R | F_R K | F_R K^2]
        B.setflags(write=False)
        object.__setattr__(self, "_B", B)
        ee_R = quat_to_matrix(self.ee_quat)
        ee_R.setflags(write=False)
        object.__setattr__(self, "_ee_R", ee_R)

    # ----------------------------------------------------------------- loading

    @classmethod
    def from_mjcf(
        cls,
        source: Any,
        *,
        ee_site: str | None = None,
        ee_body: str | None = None,
        joints: Sequence[str] | None = None,
        first_joint: str | None = None,
        base_body: str | None = None,
        tcp_offset: tuple[ArrayLike, ArrayLike] | None = None,
        qd_max: ArrayLike | None = None,
        qdd_max: ArrayLike | None = None,
        qddd_max: ArrayLike | None = None,
        limits: JointLimits | None = None,
        unlimited_range: tuple[float, float] = UNLIMITED_RANGE,
        name: str | None = None,
    ) -> ArmModel:
        """The chain from ``base_body`` to an end-effector site or body of a MuJoCo model.

        Parameters
        ----------
        source : str, Path, mujoco.MjModel or mujoco.MjSpec
            An MJCF or URDF file (loaded by ``mujoco.MjModel.from_xml_path``),
            a spec (compiled here) or a compiled model.
        ee_site : str, optional
            The end-effector site; exactly one of ``ee_site``, ``ee_body``.
        ee_body : str, optional
            A body whose frame is the end effector.
        joints : sequence of str, optional
            The chain's joints, base to tip: every joint on the model's path
            from ``base_body`` to the end effector, each a hinge.
        first_joint : str, optional
            Instead of ``joints``: the chain is every joint on the path from
            this one to the end effector.
        base_body : str, optional
            The body whose frame is the base frame.  Default: the parent of
            the first joint's body, or the world if neither ``joints`` nor
            ``first_joint`` is given (then the chain is every joint above the
            end effector).
        tcp_offset : (pos, quat), optional
            Tool-centre-point offset in the end-effector frame: position (3,)
            m and unit quaternion (4,) (w, x, y, z).
        qd_max, qdd_max, qddd_max : float or array_like, shape (n,)
            Joint speed (rad/s), acceleration (rad/s^2) and jerk (rad/s^3)
            limits, > 0; required unless ``limits`` is given (an MJCF does not
            hold them).
        limits : JointLimits, optional
            All limits of the ``n`` joints, overriding the model's ranges.
        unlimited_range : (float, float)
            Position range, rad, of a joint the model leaves unlimited.
        name : str, optional
            The arm's name; default the file's stem, or ``"arm"``.

        Returns
        -------
        ArmModel

        Raises
        ------
        ConfigError
            An unreadable model; not exactly one end effector; a chain that is
            not serial (a listed joint off the path from the base to the end
            effector, out of order, or a joint on that path left out); a
            non-revolute joint on the chain; missing or invalid limits.
        UnknownNameError
            An unknown site, body or joint; the message lists the valid ones.
        BackendError
            MuJoCo is not installed.
        """
        model = _load_model(source)
        if name is None:
            name = Path(source).stem if isinstance(source, (str, Path)) else "arm"
        import mujoco

        obj = mujoco.mjtObj
        bodies = [model.body(i).name for i in range(model.nbody)]
        jnames = [model.joint(i).name for i in range(model.njnt)]

        def body_id(b: str) -> int:
            i = mujoco.mj_name2id(model, obj.mjOBJ_BODY, b) if isinstance(b, str) else -1
            if i < 0:
                raise UnknownNameError("body", str(b), [x for x in bodies if x])
            return int(i)

        def joint_id(j: str) -> int:
            i = mujoco.mj_name2id(model, obj.mjOBJ_JOINT, j) if isinstance(j, str) else -1
            if i < 0:
                raise UnknownNameError("joint", str(j), [x for x in jnames if x])
            return int(i)

        # end effector: its body and its pose in that body
        if (ee_site is None) == (ee_body is None):
            raise ConfigError("give exactly one of ee_site and ee_body")
        if ee_site is not None:
            sid = mujoco.mj_name2id(model, obj.mjOBJ_SITE, ee_site) if isinstance(ee_site, str) else -1
            if sid < 0:
                raise UnknownNameError(
                    "site", str(ee_site), [model.site(i).name for i in range(model.nsite)
                                           if model.site(i).name])
            ee_b = int(model.site_bodyid[sid])
            ee_local = (np.array(model.site_pos[sid]), quat_to_matrix(model.site_quat[sid]))
            ee_name = ee_site
        else:
            ee_b = body_id(ee_body)  # type: ignore[arg-type]
            ee_local = (np.zeros(3), np.eye(3))
            ee_name = ee_body  # type: ignore[assignment]

        # the chain's joints
        if joints is not None and first_joint is not None:
            raise ConfigError("give joints or first_joint, not both")
        listed: list[int] | None = None
        if joints is not None:
            if isinstance(joints, str) or not isinstance(joints, Sequence) or not joints:
                raise ConfigError(f"joints must be a non-empty list of joint names, got {joints!r}")
            listed = [joint_id(j) for j in joints]
            if len(set(listed)) != len(listed):
                raise ConfigError(f"joints lists a joint twice: {list(joints)}")
        start = listed[0] if listed else (joint_id(first_joint) if first_joint is not None else None)
        if base_body is not None:
            base = body_id(base_body)
        elif start is not None:
            base = int(model.body_parentid[model.jnt_bodyid[start]])
        else:
            base = 0

        path = [ee_b]  # bodies below the base down to the end effector's
        while path[-1] != base:
            if path[-1] == 0:
                raise ConfigError(
                    f"the end effector {ee_name!r} (body {bodies[ee_b]!r}) is not below the "
                    f"base body {bodies[base]!r}; its ancestors are: "
                    f"{', '.join(bodies[b] for b in path[1:] + [0]) or 'world'}"
                )
            path.append(int(model.body_parentid[path[-1]]))
        path = path[-2::-1] if len(path) > 1 else []
        on_path = [j for b in path for j in range(model.body_jntadr[b],
                                                  model.body_jntadr[b] + model.body_jntnum[b])]
        path_names = [jnames[j] for j in on_path]
        where = (f"on the path from the base body {bodies[base]!r} to the end effector "
                 f"{ee_name!r}")
        if listed is not None:
            for j in listed:
                if j not in on_path:
                    raise ConfigError(
                        f"joints do not form a serial chain: {jnames[j]!r} (body "
                        f"{bodies[model.jnt_bodyid[j]]!r}) is not {where}; the joints there are: "
                        f"{', '.join(path_names) or 'none'}"
                    )
            if listed != sorted(listed, key=on_path.index):
                raise ConfigError(f"joints must be listed base to tip: "
                                  f"{', '.join(jnames[j] for j in sorted(listed, key=on_path.index))}")
            missing = [jnames[j] for j in on_path if j not in listed]
            if missing:
                raise ConfigError(
                    f"joint(s) {', '.join(map(repr, missing))} lie {where} but are not in "
                    f"joints: the chain would not be serial; list them or choose another "
                    f"base_body (the joints there are: {', '.join(path_names)})"
                )
            chain = listed
        elif start is not None:
            if start not in on_path:
                raise ConfigError(f"first_joint {jnames[start]!r} is not {where}; the joints "
                                  f"there are: {', '.join(path_names) or 'none'}")
            chain = on_path[on_path.index(start):]
        else:
            chain = on_path
        if not chain:
            raise ConfigError(f"there are no joints {where}")
        hinge = int(mujoco.mjtJoint.mjJNT_HINGE)
        kinds = {int(v): k for k, v in (("free", mujoco.mjtJoint.mjJNT_FREE),
                                        ("ball", mujoco.mjtJoint.mjJNT_BALL),
                                        ("slide", mujoco.mjtJoint.mjJNT_SLIDE),
                                        ("hinge", mujoco.mjtJoint.mjJNT_HINGE))}
        for j in chain:
            if int(model.jnt_type[j]) != hinge:
                raise ConfigError(
                    f"joint {jnames[j]!r} is a {kinds.get(int(model.jnt_type[j]), '?')} joint; "
                    f"an arm chain has revolute (hinge) joints only (choose base_body or "
                    f"first_joint below it)"
                )

        # fixed transforms: accumulate bodies (and anchors) between the joints
        R_acc, p_acc = np.eye(3), np.zeros(3)
        pos_l, rot_l = [], []
        for b in path:
            R_b = quat_to_matrix(model.body_quat[b])
            p_acc = p_acc + R_acc @ model.body_pos[b]
            R_acc = R_acc @ R_b
            for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
                anchor = np.array(model.jnt_pos[j])
                pos_l.append(p_acc + R_acc @ anchor)
                rot_l.append(R_acc)
                R_acc, p_acc = np.eye(3), -anchor
        R_ee = R_acc @ ee_local[1]
        p_ee = p_acc + R_acc @ ee_local[0]
        if tcp_offset is not None:
            p_ee, R_ee = _apply_tcp(p_ee, R_ee, tcp_offset)

        n = len(chain)
        if limits is None:
            lo = np.array([model.jnt_range[j][0] if model.jnt_limited[j] else unlimited_range[0]
                           for j in chain], dtype=float)
            hi = np.array([model.jnt_range[j][1] if model.jnt_limited[j] else unlimited_range[1]
                           for j in chain], dtype=float)
            limits = _make_limits(name, lo, hi, qd_max, qdd_max, qddd_max)
        elif any(v is not None for v in (qd_max, qdd_max, qddd_max)):
            raise ConfigError("give limits or qd_max/qdd_max/qddd_max, not both")
        elif not isinstance(limits, JointLimits) or limits.q_min.shape != (n,):
            raise ConfigError(f"limits must be JointLimits of the chain's {n} joints "
                              f"({', '.join(jnames[j] for j in chain)})")
        return cls(
            name=name,
            joint_names=tuple(jnames[j] for j in chain),
            base_body=bodies[base],
            ee_frame=ee_name,
            joint_pos=np.array(pos_l),
            joint_quat=matrix_to_quat(np.array(rot_l)),
            joint_axis=np.array([model.jnt_axis[j] for j in chain]),
            joint_ref=np.array([model.qpos0[model.jnt_qposadr[j]] for j in chain]),
            ee_pos=p_ee,
            ee_quat=matrix_to_quat(R_ee),
            limits=limits,
            source=str(Path(source).resolve()) if isinstance(source, (str, Path)) else None,
        )

    def with_tcp_offset(self, tcp_offset: tuple[ArrayLike, ArrayLike]) -> ArmModel:
        """The same arm with its end-effector frame moved by a tool offset.

        Parameters
        ----------
        tcp_offset : (pos, quat)
            Tool-centre-point offset in the current end-effector frame:
            position (3,) m and unit quaternion (4,) (w, x, y, z), as
            ``from_mjcf(..., tcp_offset=...)``.

        Returns
        -------
        ArmModel
            Same chain, limits and names; ``ee_pos``/``ee_quat`` include the offset.

        Raises
        ------
        ConfigError
            ``tcp_offset`` is not a position and a non-zero quaternion.
        """
        p_ee, R_ee = _apply_tcp(np.array(self.ee_pos), np.array(self._ee_R), tcp_offset)
        return replace(self, ee_pos=p_ee, ee_quat=matrix_to_quat(R_ee))

    # ----------------------------------------------------------------- kinematics

    @property
    def n_joints(self) -> int:
        """Number of joints ``n`` of the chain."""
        return len(self.joint_names)

    def _check_q(self, q: ArrayLike, name: str = "q") -> NDArray[np.float64]:
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"{name} must be a numeric array, got {type(q).__name__}") from exc
        if arr.ndim < 1 or arr.shape[-1] != self.n_joints:
            raise InvalidInputError(
                f"{name} must have shape (..., {self.n_joints}) for arm {self.name!r} "
                f"({', '.join(self.joint_names)}), got {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise InvalidInputError(f"{name} contains NaN or infinite entries")
        return arr

    def _chain(self, q: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Joint axes and anchors and the end-effector pose of joint rows (N, n).

        Returns
        -------
        axes : ndarray, shape (N, n, 3)
            Unit joint axes in the base frame.
        anchors : ndarray, shape (N, n, 3)
            Joint anchors in the base frame, m.
        p_ee : ndarray, shape (N, 3)
            End-effector position, m.
        R_ee : ndarray, shape (N, 3, 3)
            End-effector rotation matrix.
        """
        N, n = q.shape
        theta = q - self.joint_ref
        c, s = np.cos(theta).T, np.sin(theta).T  # (n, N)
        # component-major layout (row, column, N): per-joint constants broadcast
        R = np.zeros((3, 3, N))
        R[0, 0] = R[1, 1] = R[2, 2] = 1.0
        p = np.zeros((3, N))
        axes = np.empty((n, 3, N))
        anchors = np.empty((n, 3, N))
        for i in range(n):
            p = p + np.einsum("rcn,c->rn", R, self.joint_pos[i])
            # R F_R Rot(a, theta) = R F_R (I + sin K + (1 - cos) K^2), with the
            # constant [F_R | F_R K | F_R K^2] (3, 9) in one product
            RB = np.einsum("rcn,ck->rkn", R, self._B[i]).reshape(3, 3, 3, N)
            R = RB[:, 0] + s[i] * RB[:, 1] + (1.0 - c[i]) * RB[:, 2]
            axes[i] = np.einsum("rcn,c->rn", R, self.joint_axis[i])
            anchors[i] = p
        p_ee = p + np.einsum("rcn,c->rn", R, self.ee_pos)
        R_ee = np.einsum("rcn,ck->nrk", R, self._ee_R)
        return axes.transpose(2, 0, 1), anchors.transpose(2, 0, 1), p_ee.T, R_ee

    def _pose_rows(self, rows: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        """End-effector positions (N, 3) and rotation matrices (N, 3, 3), in chunks."""
        N = rows.shape[0]
        pos = np.empty((N, 3))
        rot = np.empty((N, 3, 3))
        for i in range(0, N, _CHUNK):
            _, _, pos[i : i + _CHUNK], rot[i : i + _CHUNK] = self._chain(rows[i : i + _CHUNK])
        return pos, rot

    def fk(self, q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """End-effector pose in the base frame.

        Parameters
        ----------
        q : array_like, shape (..., n)
            Joint angles, rad (the model's ``qpos``).

        Returns
        -------
        pos : ndarray, shape (..., 3)
            Position, m.
        quat : ndarray, shape (..., 4)
            Orientation, unit (w, x, y, z), ``w >= 0``.

        Raises
        ------
        InvalidInputError
            ``q`` does not end in ``n`` or is not finite.
        """
        q = self._check_q(q)
        lead = q.shape[:-1]
        pos, rot = self._pose_rows(q.reshape(-1, self.n_joints))
        return pos.reshape(lead + (3,)), matrix_to_quat(rot).reshape(lead + (4,))

    def fk_matrix(self, q: ArrayLike) -> NDArray[np.float64]:
        """End-effector pose as homogeneous transforms (..., 4, 4), m; see :meth:`fk`."""
        q = self._check_q(q)
        lead = q.shape[:-1]
        pos, rot = self._pose_rows(q.reshape(-1, self.n_joints))
        T = np.zeros((pos.shape[0], 4, 4))
        T[:, :3, :3] = rot
        T[:, :3, 3] = pos
        T[:, 3, 3] = 1.0
        return T.reshape(lead + (4, 4))

    @staticmethod
    def _jac(axes: NDArray, anchors: NDArray, p_ee: NDArray) -> NDArray[np.float64]:
        """Geometric Jacobians (N, 6, n) from axes and anchors (N, n, 3) and p_ee (N, 3)."""
        J = np.empty((axes.shape[0], 6, axes.shape[1]))
        J[:, :3] = np.cross(axes, p_ee[:, None, :] - anchors).transpose(0, 2, 1)
        J[:, 3:] = axes.transpose(0, 2, 1)
        return J

    def jacobian(self, q: ArrayLike) -> NDArray[np.float64]:
        """Geometric Jacobian of the end effector.

        Parameters
        ----------
        q : array_like, shape (..., n)
            Joint angles, rad.

        Returns
        -------
        J : ndarray, shape (..., 6, n)
            Rows 0-2: linear velocity of the end-effector point (m/s per
            rad/s), rows 3-5: angular velocity (rad/s per rad/s), both in the
            base frame's axes.

        Raises
        ------
        InvalidInputError
            ``q`` does not end in ``n`` or is not finite.
        """
        q = self._check_q(q)
        lead = q.shape[:-1]
        axes, anchors, p_ee, _ = self._chain(q.reshape(-1, self.n_joints))
        return self._jac(axes, anchors, p_ee).reshape(lead + (6, self.n_joints))

    # ----------------------------------------------------------------- IK

    def ik(
        self,
        pos: ArrayLike,
        quat: ArrayLike,
        q_init: ArrayLike,
        q_rest: ArrayLike | None = None,
        *,
        damping: float = 5e-3,
        iters_first: int = 40,
        iters_per_step: int = 1,
        iters_extra: int = 4,
        nullspace_gain: float = 0.01,
        extrapolate: bool = True,
        max_task_step: float = 0.1,
        max_joint_step: float = 0.5,
        tol_pos: float = 1e-3,
        tol_rot: float = 1e-2,
    ) -> IKResult:
        """Damped-least-squares IK of end-effector pose trajectories, batched and warm-started.

        The algorithm, options and defaults of
        :func:`dereps.robots.panda.ik_trajectory` (see there for the
        iteration, the trust region, the damping and the joint-limit
        clamping) on this chain and within ``limits``.  The posture term
        ``z = nullspace_gain (q_rest - q)`` acts for ``n > 6`` joints only:
        a chain of 6 or fewer has no null space to spend on it.

        Parameters
        ----------
        pos : array_like, shape (..., G, 3)
            Target positions, m, base frame.
        quat : array_like, shape (..., G, 4)
            Target orientations (w, x, y, z), base frame; normalised here.
        q_init : array_like, shape (..., n) or (n,)
            Initial guess for step 0, rad, within the joint limits.
        q_rest : array_like, shape (..., n) or (n,), optional
            Posture of the null-space term, rad; default ``q_init``.
        damping, iters_first, iters_per_step, iters_extra, nullspace_gain, extrapolate,
        max_task_step, max_joint_step, tol_pos, tol_rot
            As in :func:`dereps.robots.panda.ik_trajectory`.

        Returns
        -------
        IKResult
            ``q`` (..., G, n) rad within the limits, ``pos_error`` (..., G) m,
            ``rot_error`` (..., G) rad, ``ok`` (...) where every step is within
            the tolerances.  Failures are reported, never raised.

        Raises
        ------
        InvalidInputError
            Wrong shapes, non-finite entries, zero quaternions, ``q_init``
            outside the joint limits.
        ConfigError
            Non-positive damping, tolerances, trust region or iteration counts.
        """
        try:
            pos_a = np.asarray(pos, dtype=float)
            quat_a = np.asarray(quat, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError("pos and quat must be numeric arrays") from exc
        if pos_a.ndim < 2 or pos_a.shape[-1] != 3 or pos_a.shape[-2] < 1:
            raise InvalidInputError(f"pos must have shape (..., G, 3), G >= 1, got {pos_a.shape}")
        if quat_a.shape != pos_a.shape[:-1] + (4,):
            raise InvalidInputError(f"quat must have shape {pos_a.shape[:-1] + (4,)} to match "
                                    f"pos {pos_a.shape}, got {quat_a.shape}")
        if not (np.all(np.isfinite(pos_a)) and np.all(np.isfinite(quat_a))):
            raise InvalidInputError("pos or quat contains NaN or infinite entries")
        qn = np.linalg.norm(quat_a, axis=-1, keepdims=True)
        if np.any(qn < 1e-6):
            raise InvalidInputError("quat contains (near-)zero quaternions")
        quat_a = quat_a / qn
        nj = self.n_joints
        lead, G = pos_a.shape[:-2], pos_a.shape[-2]
        q0 = self._check_q(q_init, "q_init")
        qr = q0 if q_rest is None else self._check_q(q_rest, "q_rest")
        try:
            q0 = np.broadcast_to(q0, lead + (nj,))
            qr = np.broadcast_to(qr, lead + (nj,))
        except ValueError:
            raise InvalidInputError(
                f"q_init {np.shape(q_init)} and q_rest {np.shape(q_rest)} must broadcast to "
                f"{lead + (nj,)}"
            ) from None
        lo, hi = self.limits.q_min, self.limits.q_max
        if np.any(q0 < lo - 1e-9) or np.any(q0 > hi + 1e-9):
            raise InvalidInputError(f"q_init is outside the joint limits of arm {self.name!r}: "
                                    f"q_min {lo.tolist()}, q_max {hi.tolist()}")
        options = dict(
            lam02=_positive("damping", damping) ** 2,
            iters_first=_positive("iters_first", iters_first, integer=True),
            iters_per_step=_positive("iters_per_step", iters_per_step, integer=True),
            iters_extra=_positive("iters_extra", iters_extra, integer=True, allow_zero=True),
            k_null=_positive("nullspace_gain", nullspace_gain, allow_zero=True) if nj > 6 else 0.0,
            max_task=_positive("max_task_step", max_task_step),
            max_joint=_positive("max_joint_step", max_joint_step),
            tol_pos=_positive("tol_pos", tol_pos),
            tol_rot=_positive("tol_rot", tol_rot),
            extrapolate=bool(extrapolate),
        )
        n = int(np.prod(lead, dtype=int))
        q_out, pos_err, rot_err = self._ik_rows(
            np.ascontiguousarray(pos_a.reshape(n, G, 3)),
            np.ascontiguousarray(quat_a.reshape(n, G, 4)),
            np.clip(q0.reshape(n, nj), lo, hi),
            np.ascontiguousarray(qr.reshape(n, nj)),
            **options,  # type: ignore[arg-type]
        )
        ok = np.all((pos_err <= options["tol_pos"]) & (rot_err <= options["tol_rot"]), axis=-1)
        return IKResult(q=q_out.reshape(lead + (G, nj)), pos_error=pos_err.reshape(lead + (G,)),
                        rot_error=rot_err.reshape(lead + (G,)), ok=ok.reshape(lead))

    def _ik_rows(
        self,
        pos: NDArray[np.float64],
        quat: NDArray[np.float64],
        q0: NDArray[np.float64],
        q_rest: NDArray[np.float64],
        **options: Any,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The loop of :meth:`ik` over rows: targets (n, G, 3|4), starts (n, nj) -> q, errors.

        :func:`dereps.robots.dls_ik.dls_ik_rows` (the Panda's loop; validated
        ``options`` as there) with this chain's FK and Jacobian; with numba
        (:func:`dereps.compiled.numba_enabled`) its compiled twin,
        :func:`dereps.robots._chain_numba.ik_rows`.
        """
        if numba_enabled():
            return self._ik_rows_compiled(pos, quat, q0, q_rest, **options)

        def pose(q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], Any]:
            axes, anchors, p_c, R_c = self._chain(q)
            return p_c, R_c, (axes, anchors, p_c)

        def jacobian(ctx: Any) -> NDArray[np.float64]:
            return self._jac(*ctx)  # a new array at every call

        return dls_ik_rows(pos, quat, q0, q_rest, pose=pose, jacobian=jacobian,
                           pose_rows=self._pose_rows, q_min=self.limits.q_min,
                           q_max=self.limits.q_max, **options)


    def _ik_rows_compiled(
        self,
        pos: NDArray[np.float64],
        quat: NDArray[np.float64],
        q0: NDArray[np.float64],
        q_rest: NDArray[np.float64],
        **o: Any,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`_ik_rows` by the compiled loop (same arguments and results, to rounding)."""
        from dereps.robots import _chain_numba

        n, G = pos.shape[:2]
        out = np.empty((n, G, self.n_joints))
        pos_err = np.empty((n, G))
        rot_err = np.empty((n, G))
        c = np.ascontiguousarray
        _chain_numba.ik_rows(
            pos, quat, c(q0), c(q_rest), c(self.limits.q_min), c(self.limits.q_max),
            c(self.joint_pos), c(self._B), c(self.joint_axis), c(self.joint_ref), c(self.ee_pos),
            c(self._ee_R), float(o["lam02"]), int(o["iters_first"]), int(o["iters_per_step"]),
            int(o["iters_extra"]), float(o["k_null"]), float(o["max_task"]),
            float(o["max_joint"]), *schedule_thresholds(o["tol_pos"], o["tol_rot"]),
            bool(o["extrapolate"]), out, pos_err, rot_err,
        )
        return out, pos_err, rot_err


# --------------------------------------------------------------------------- model loading


def _load_model(source: Any) -> Any:
    """A compiled ``mujoco.MjModel`` of ``source`` (path, MjSpec or MjModel)."""
    try:
        import mujoco
    except ImportError:
        raise BackendError(
            "reading an arm from its model needs MuJoCo; install the 'sim' extra: "
            "pip install 'dereps[sim]'"
        ) from None
    if isinstance(source, mujoco.MjModel):
        return source
    if isinstance(source, mujoco.MjSpec):
        try:
            return source.compile()
        except ValueError as exc:
            raise ConfigError(f"the arm's MjSpec does not compile: {exc}") from exc
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.is_file():
            raise ConfigError(f"arm model file {str(path)!r} does not exist")
        try:
            return mujoco.MjModel.from_xml_path(str(path))
        except ValueError as exc:
            raise ConfigError(f"cannot load the arm model {path.name!r}: {exc}") from exc
    raise ConfigError(
        f"an arm model is an MJCF/URDF path, a mujoco.MjSpec or a mujoco.MjModel, "
        f"got {type(source).__name__}"
    )
