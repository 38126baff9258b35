"""MuJoCo physics backend: commanded TCP poses -> IK -> joint servos -> contact physics.

:class:`MujocoBackend` executes a :class:`~dereps.sim.rollout.PoseCommand`
batch and returns a :class:`~dereps.sim.rollout.Rollout` with the same
layout as the kinematic backend (``backend="mujoco"``), sampled at the
command's time grid.

Pipeline of :meth:`MujocoBackend.execute`
------------------------------------------
1. Inverse kinematics of every commanded pose with ``rig.ik_trajectory``
   (official joint angles; the public stage :meth:`MujocoBackend.joint_command`).
   Samples whose IK fails are still simulated (so every array is finite)
   but flagged ``failed`` with the reason.
2. The joint trajectory (``G`` grid points) is interpolated to the physics
   steps (``cubic``: C2 spline through the grid points; ``linear``), giving a
   position and a velocity setpoint per step, mapped to the asset's joint
   zero (:func:`~dereps.sim.mujoco.scene.official_to_asset`), plus a
   feed-forward torque: the inverse dynamics (``mj_inverse``, no contacts)
   of the reference at the grid points, interpolated linearly.  The arms
   start at rest at the first grid point.  The rig's joint limits
   (``rig.limits``) hold: setpoints are clipped to the joint range, and a
   sample whose command exceeds a speed or acceleration limit
   (:func:`~dereps.robots.joint_limits.command_usage`, recorded in
   ``Rollout.limit_usage``) has its setpoint stream rate-limited as
   ``franka::limitRate`` would (:mod:`dereps.sim.rate_limit`): the arm lags
   and overshoots instead of moving faster than it can.
3. Gripper setpoints follow the scene's grasp schedule: open until
   ``grasp.time`` (or the close times given to
   :meth:`MujocoBackend.execute_joint_targets` as ``grip_close``), then a ramp
   of ``close_duration`` seconds to the squeezing target.  In
   ``grasp_mode="weld"`` a weld is also switched on then (see below).
4. The ``K`` samples run in C with :func:`mujoco.rollout` (one ``MjData``
   per thread, controls streamed through the ``CTRL`` (and ``EQ_ACTIVE``)
   control spec): no Python loop over physics steps.  Samples are processed
   in chunks so that the per-step control and sensor buffers stay below
   ``memory_budget_mb``.
5. Sensors (``framepos``/``framequat`` of the TCP sites, the objects and the
   base; ``jointpos``/``jointvel``; a clock) are read at the grid steps.
   Every physics step is checked: non-finite values, an automatic MuJoCo
   reset (clock jumps back: ``mjWARN_BADQACC``), joint speeds beyond
   ``max_joint_speed`` or objects travelling more than ``max_object_travel``
   flag the sample ``failed`` ("unstable physics ...") and freeze its
   record at the last good step; the batch keeps going.

Determinism: every sample starts from a fully specified state (``FULLPHYSICS``
and a zero warm start); results do not depend on ``nthread`` or the chunking.

Weld mode
---------
``grasp_mode="weld"`` adds, per grasp, a weld between the arm's link 7 and
the object.  Its relative pose is the *planned* one: link 7 at the IK
solution of the grasp time and the object at its initial pose.  It is
switched on at ``grasp.time`` only if the planned TCP is within
``grasp.tolerance`` of the grasp point (as in the kinematic backend);
otherwise the object is not attached.  Each sample gets its own copy of the
(physics-only, ~1 MB) model carrying its weld poses.  The fingers close as in
friction mode.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import time as _time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import mujoco
import mujoco.rollout
import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.errors import BackendError, ConfigError, InvalidInputError, UnknownNameError
from dereps.robots.joint_limits import command_usage
from dereps.rotations import quat_conjugate, quat_multiply, quat_normalize, rotate
from dereps.sim.command import validate_command
from dereps.sim.mujoco.reaction import lead_base_motion, predict_base_motion
from dereps.sim.mujoco.scene import (
    FINGER_OPEN,
    SceneLayout,
    SceneOptions,
    build_model,
)
from dereps.sim.rate_limit import rate_limit
from dereps.sim.rollout import PoseCommand, Rollout
from dereps.sim.scene import Scene

__all__ = ["MujocoBackend", "BackendConfig", "INTERPOLATIONS"]

INTERPOLATIONS = ("cubic", "linear")
_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
_CTRL = mujoco.mjtState.mjSTATE_CTRL.value
_EQ = mujoco.mjtState.mjSTATE_EQ_ACTIVE.value


@dataclass(frozen=True)
class BackendConfig:
    """Execution options of :class:`MujocoBackend` (physics options are in :class:`SceneOptions`).

    Attributes
    ----------
    nthread : int
        Threads of :func:`mujoco.rollout` (one ``MjData`` each).
    interpolation : {"cubic", "linear"}
        Interpolation of the joint trajectory between grid points.
    close_duration : float
        Duration of the gripper closing ramp, s.
    max_joint_speed : float
        A joint faster than this (rad/s) means the simulation diverged.
    max_object_travel : float
        An object farther than this (m) from its initial position means the
        simulation diverged (ejected object).
    feedforward : bool
        Stream the inverse-dynamics torque of the reference motion to the
        servos (see :class:`~dereps.sim.mujoco.scene.ServoGains`).
    memory_budget_mb : float
        Upper bound of the per-step control + sensor buffers of one
        :func:`mujoco.rollout` call, MB; the batch is chunked to fit.
    ik_options : tuple of (str, value) pairs
        Keyword arguments passed to ``rig.ik_trajectory``.
    reaction_lead : int
        On a free-floating rig: fixed-point iterations in which the IK leads
        the base's predicted reaction to the arms
        (:mod:`dereps.sim.mujoco.reaction`), so that the grippers reach their
        world-frame targets while the body turns; 0: the IK assumes the body
        at its initial pose.  No effect on a fixed base.
    """

    nthread: int = 1
    interpolation: str = "cubic"
    close_duration: float = 0.3
    max_joint_speed: float = 10.0
    max_object_travel: float = 5.0
    memory_budget_mb: float = 256.0
    feedforward: bool = True
    ik_options: tuple[tuple[str, Any], ...] = ()
    reaction_lead: int = 0

    def __post_init__(self) -> None:
        if (isinstance(self.reaction_lead, bool) or not isinstance(self.reaction_lead, int | np.integer)
                or not 0 <= self.reaction_lead <= 10):
            raise ConfigError(f"reaction_lead must be an integer in [0, 10], got {self.reaction_lead!r}")
        if not isinstance(self.nthread, int | np.integer) or self.nthread < 1:
            raise ConfigError(f"nthread must be a positive integer, got {self.nthread!r}")
        if self.interpolation not in INTERPOLATIONS:
            raise UnknownNameError("interpolation", str(self.interpolation), INTERPOLATIONS)
        if not (np.isfinite(self.close_duration) and self.close_duration >= 0):
            raise ConfigError(f"close_duration must be >= 0 s, got {self.close_duration}")
        if not self.max_joint_speed > 0 or not self.max_object_travel > 0:
            raise ConfigError("max_joint_speed and max_object_travel must be > 0")
        if not self.memory_budget_mb > 0:
            raise ConfigError(f"memory_budget_mb must be > 0, got {self.memory_budget_mb}")


def _check_command(command: Any, n_arms: int) -> tuple[NDArray, NDArray, NDArray]:
    """Validate a PoseCommand; returns (time, pos, quat) as float arrays."""
    validate_command(command, n_arms)
    if not isinstance(command, PoseCommand):
        raise InvalidInputError(f"command must be a PoseCommand, got {type(command).__name__}")
    t = np.asarray(command.time, dtype=float)
    pos = np.asarray(command.pos, dtype=float)
    quat = np.asarray(command.quat, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InvalidInputError(f"command.time must have shape (G,) with G >= 2, got {t.shape}")
    G = t.size
    if pos.ndim != 4 or pos.shape[1:] != (G, n_arms, 3):
        raise InvalidInputError(f"command.pos must have shape (K, {G}, {n_arms}, 3), got {pos.shape}")
    if quat.shape != pos.shape[:3] + (4,):
        raise InvalidInputError(
            f"command.quat must have shape {pos.shape[:3] + (4,)}, got {quat.shape}"
        )
    if pos.shape[0] < 1:
        raise InvalidInputError("command has no samples (K = 0)")
    for name, arr in (("time", t), ("pos", pos), ("quat", quat)):
        if not np.all(np.isfinite(arr)):
            raise InvalidInputError(f"command.{name} has non-finite entries")
    if abs(t[0]) > 1e-12 or np.any(np.diff(t) <= 0):
        raise InvalidInputError("command.time must start at 0 and be strictly increasing")
    if np.any(np.linalg.norm(quat, axis=-1) < 1e-9):
        raise InvalidInputError("command.quat has zero quaternions")
    return t, pos, quat_normalize(quat)


class MujocoBackend:
    """Execute pose commands with MuJoCo contact physics.

    Parameters
    ----------
    rig : dereps.robots.rig.Rig
        Arms (Franka Panda + Hand) and base (fixed or free-floating).
    scene : dereps.sim.scene.Scene
        Objects and grasps.
    timestep : float
        Physics step, s.
    nthread : int, optional
        Rollout threads; default ``os.cpu_count()``.
    grasp_mode : {"friction", "weld"}
        See the module docstring.
    supports : bool or tuple of str
        Pedestals under the objects (see :class:`SceneOptions`).
    interpolation : {"cubic", "linear"}
    scene_options : SceneOptions, optional
        Further physics options; ``timestep``, ``grasp_mode`` and
        ``supports`` given explicitly override its fields.
    **config
        Fields of :class:`BackendConfig` (``close_duration``,
        ``max_joint_speed``, ``max_object_travel``, ``memory_budget_mb``,
        ``ik_options`` as a dict).

    Attributes
    ----------
    name : str
        ``"mujoco"``.
    model : mujoco.MjModel
        The physics model (visual meshes discarded).
    layout : SceneLayout
    options : SceneOptions
    config : BackendConfig
    """

    name = "mujoco"

    def __init__(
        self,
        rig: Any,
        scene: Scene | None = None,
        *,
        timestep: float | None = None,
        nthread: int | None = None,
        grasp_mode: str | None = None,
        supports: bool | tuple[str, ...] | None = None,
        interpolation: str = "cubic",
        scene_options: SceneOptions | None = None,
        **config: Any,
    ) -> None:
        scene = Scene() if scene is None else scene
        opts = scene_options or SceneOptions()
        if not isinstance(opts, SceneOptions):
            raise ConfigError(f"scene_options must be a SceneOptions, got {type(opts).__name__}")
        overrides: dict[str, Any] = {
            k: v for k, v in (("timestep", timestep), ("grasp_mode", grasp_mode),
                              ("supports", supports)) if v is not None
        }
        if isinstance(overrides.get("supports"), list):
            overrides["supports"] = tuple(overrides["supports"])
        self.options = dataclasses.replace(opts, **overrides)
        if "ik_options" in config:
            ik = config["ik_options"]
            config["ik_options"] = tuple(sorted(dict(ik).items())) if ik else ()
        valid = {f.name for f in dataclasses.fields(BackendConfig)} - {"nthread", "interpolation"}
        unknown = set(config) - valid
        if unknown:
            raise UnknownNameError("MuJoCo backend option", sorted(unknown)[0],
                                   valid | {"timestep", "nthread", "grasp_mode", "supports",
                                            "interpolation", "scene_options"})
        n = (os.cpu_count() or 1) if nthread is None else nthread
        self.config = BackendConfig(nthread=n, interpolation=interpolation, **config)
        self.rig = rig
        self.scene = scene

        self.model, self.layout = build_model(rig, scene, self.options, visual=False)
        self._render_model: mujoco.MjModel | None = None
        self._id_model: mujoco.MjModel | None = None
        self._id_data: mujoco.MjData | None = None
        self._datas = [mujoco.MjData(self.model) for _ in range(self.config.nthread)]
        L = self.layout
        J = L.max_joints
        per_arm = 3 * J + 2
        base = np.arange(L.n_arms)[:, None] * per_arm
        self._regular_ctrl = (
            L.unpadded
            and self.model.nu == L.n_arms * per_arm
            and np.array_equal(L.arm_ctrl_pos, base + 3 * np.arange(J))
            and np.array_equal(L.arm_ctrl_vel, base + 3 * np.arange(J) + 1)
            and np.array_equal(L.arm_ctrl_ff, base + 3 * np.arange(J) + 2)
            and np.array_equal(L.finger_ctrl, base + 3 * J + np.arange(2))
        )
        self._mask = L.joint_mask  # (A, J): joints, not padding
        # per-arm joint limits as (A, J) arrays (padding: no range, unit rates)
        lims = _arm_limits(rig, L.n_arms)
        self._lo = np.full((L.n_arms, J), -np.inf)
        self._hi = np.full((L.n_arms, J), np.inf)
        self._qd_max = np.ones((L.n_arms, J))
        self._qdd_max = np.ones((L.n_arms, J))
        for a, lim in enumerate(lims):
            n = L.n_joints[a]
            self._lo[a, :n], self._hi[a, :n] = lim.q_min, lim.q_max
            self._qd_max[a, :n], self._qdd_max[a, :n] = lim.qd_max, lim.qdd_max
        self._pool: mujoco.rollout.Rollout | None = None
        self._scratch = mujoco.MjData(self.model)
        self._q_init = _padded_q_init(rig, L)  # (A, J) rad, NaN padding
        self._template = self._template_state()
        self._obj_init_pos = np.array([np.asarray(o.pos, float) for o in scene.objects]).reshape(-1, 3)
        self._obj_init_quat = np.array([quat_normalize(o.quat) for o in scene.objects]).reshape(-1, 4)

    # ------------------------------------------------------------------ helpers

    @property
    def n_arms(self) -> int:
        return self.layout.n_arms

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def render_model(self) -> mujoco.MjModel:
        """Full model with visual meshes (built on first use, for rendering)."""
        if self._render_model is None:
            self._render_model, layout = build_model(self.rig, self.scene, self.options)
            if not _same_layout(layout, self.layout):
                raise BackendError("internal: render and physics models differ in layout")
        return self._render_model

    def close(self) -> None:
        """Stop the rollout thread pool (also done at garbage collection)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    def __enter__(self) -> MujocoBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _rollout_pool(self) -> mujoco.rollout.Rollout:
        if self._pool is None:
            n = self.config.nthread
            self._pool = mujoco.rollout.Rollout(nthread=n if n > 1 else 0)
        return self._pool

    def _template_state(self) -> NDArray[np.float64]:
        """FULLPHYSICS state with objects, base and fingers at their initial values."""
        m, d, L = self.model, self._scratch, self.layout
        mujoco.mj_resetData(m, d)
        for o, obj in enumerate(self.scene.objects):
            a = L.object_qpos[o]
            d.qpos[a:a + 3] = np.asarray(obj.pos, dtype=float)
            d.qpos[a + 3:a + 7] = quat_normalize(obj.quat)
        if L.floating:
            d.qpos[L.base_qpos:L.base_qpos + 3] = np.asarray(self.rig.base_pos, dtype=float)
            d.qpos[L.base_qpos + 3:L.base_qpos + 7] = quat_normalize(self.rig.base_quat)
        d.qpos[L.finger_qpos.ravel()] = FINGER_OPEN
        lo, hi = self._q_range()
        q0 = np.clip(self._q_init, lo, hi) - L.joint_offset  # asset angles
        d.qpos[L.arm_qpos[self._mask]] = q0[self._mask]
        state = np.empty(mujoco.mj_stateSize(m, _FULL))
        mujoco.mj_getState(m, d, state, _FULL)
        return state

    def initial_qpos(self) -> NDArray[np.float64]:
        """``qpos`` (nq,) of the initial scene: arms at ``q_init``, fingers open, objects placed."""
        return self._template[1:1 + self.model.nq].copy()

    def initial_state(self, q0: ArrayLike) -> NDArray[np.float64]:
        """FULLPHYSICS initial states with the arms at official joint angles ``q0``.

        Parameters
        ----------
        q0 : array_like, shape (K, A, J)
            Initial joint angles, rad (official convention; NaN or any value
            in the padding of an arm with fewer than ``J`` joints).

        Returns
        -------
        ndarray, shape (K, nstate)
        """
        q0 = np.asarray(q0, dtype=float)
        L = self.layout
        J = L.max_joints
        if q0.ndim != 3 or q0.shape[1:] != (L.n_arms, J):
            raise InvalidInputError(f"q0 must have shape (K, {L.n_arms}, {J}), got {q0.shape}")
        states = np.tile(self._template, (q0.shape[0], 1))
        m = self._mask
        states[:, 1 + L.arm_qpos[m]] = (q0 - L.joint_offset)[:, m]  # state = [time, qpos, ...]
        return states

    def _q_range(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Each arm's joint position range ``(q_min, q_max)``, (A, J) rad each (padding: +-inf)."""
        return self._lo, self._hi

    def _all_finite(self, q: NDArray) -> NDArray[np.bool_]:
        """Per sample of ``q`` (K, ..., A, J): every joint (not the padding) finite, (K,)."""
        ok = np.isfinite(q) | ~self._mask
        return np.all(ok.reshape(q.shape[0], -1), axis=1)

    # ------------------------------------------------------------------ execution

    def execute(self, command: PoseCommand) -> Rollout:
        """Run a batch of commanded TCP pose trajectories.

        :meth:`joint_command` (the IK, leading the base's reaction on a
        floating rig), then :meth:`execute_joint_targets`.

        Parameters
        ----------
        command : PoseCommand
            ``pos`` (K, G, A, 3) m and ``quat`` (K, G, A, 4) in the world
            frame, ``time`` (G,) s.

        Returns
        -------
        Rollout
            ``backend="mujoco"``, sampled at ``command.time``; ``ik_error`` is
            the largest IK position residual (m), ``info`` holds timings,
            physics step counts, finger positions ``finger_pos`` (K, G, A, 2) m
            and the joint setpoints ``joint_target`` (K, G, A, J) rad.

        Raises
        ------
        InvalidInputError
            Malformed command (shapes, non-finite values, time grid).
        """
        t0 = _time.perf_counter()
        t, q, ik_error, failed, failure = self._joint_command(command)
        ik_time = _time.perf_counter() - t0
        out = self.execute_joint_targets(t, q, ik_error=ik_error, failed=failed, failure=failure)
        out.info["ik_time_s"] = ik_time
        return out

    def joint_command(self, command: PoseCommand) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                            NDArray[np.bool_], tuple[str, ...]]:
        """The joint setpoints :meth:`execute` streams for ``command`` (its first stage).

        The IK of every commanded pose (``rig.ik_trajectory`` with the
        backend's ``ik_options``); on a free-floating rig with
        ``reaction_lead > 0`` the IK leads the base's predicted reaction
        (:mod:`dereps.sim.mujoco.reaction`), so the joints differ from the
        IK of the poses with the base at rest.  A sample whose IK gives
        non-finite angles holds the arms' initial postures.

        Parameters
        ----------
        command : PoseCommand
            ``pos`` (K, G, A, 3) m, ``quat`` (K, G, A, 4), world frame, ``time`` (G,) s.

        Returns
        -------
        q : ndarray, shape (K, G, A, J)
            Joint setpoints at ``command.time``, rad (official convention;
            NaN in the padding of an arm with fewer than ``J`` joints).
        ik_error : ndarray, shape (K,)
            Largest IK position residual of each sample, m (inf: non-finite).
        failed : ndarray of bool, shape (K,)
            Samples whose IK failed.
        failure : tuple of str
            Their reasons ('' for the others).

        Raises
        ------
        InvalidInputError
            Malformed command.
        """
        _, q, ik_error, failed, failure = self._joint_command(command)
        return q, ik_error, failed, failure

    def _joint_command(self, command: PoseCommand) -> tuple[NDArray, NDArray, NDArray, NDArray,
                                                            tuple[str, ...]]:
        """:meth:`joint_command` with the validated time grid first."""
        t, pos, quat = _check_command(command, self.n_arms)
        K = pos.shape[0]
        res = self.rig.ik_trajectory(pos, quat, **dict(self.config.ik_options))
        if self.layout.floating:
            for _ in range(self.config.reaction_lead):
                q_lead = np.clip(np.asarray(res.q, dtype=float), *self._q_range())  # as executed
                q_lead[~self._all_finite(q_lead)] = self._q_init  # as below
                q_lead = np.where(self._mask, q_lead, 0.0)
                bpos, bquat = predict_base_motion(
                    self.model, self.layout, self.initial_state(q_lead[:, 0]), t,
                    q_lead - self.layout.joint_offset)
                lpos, lquat = lead_base_motion(pos, quat, bpos, bquat, self.rig.base_pos,
                                               self.rig.base_quat)
                res = self.rig.ik_trajectory(lpos, lquat, **dict(self.config.ik_options))
        q = np.array(res.q, dtype=float)
        J = self.layout.max_joints
        if q.shape != pos.shape[:3] + (J,):
            raise BackendError(f"rig.ik_trajectory returned q of shape {q.shape}, expected "
                               f"{pos.shape[:3] + (J,)}")
        perr = np.asarray(res.pos_error, dtype=float).reshape(K, -1)
        rerr = np.asarray(res.rot_error, dtype=float).reshape(K, -1)
        ok = np.asarray(res.ok, dtype=bool).reshape(K)
        ik_error = np.where(np.isfinite(perr), perr, np.inf).max(axis=1)
        failure = ["" for _ in range(K)]
        for k in np.flatnonzero(~ok):
            failure[k] = (f"IK failed: position residual {ik_error[k]:.4g} m, "
                          f"rotation residual {np.nanmax(rerr[k]):.4g} rad")
        bad = ~self._all_finite(q)
        for k in np.flatnonzero(bad):
            failure[k] = failure[k] or "IK failed: non-finite joint angles"
            q[k] = self._q_init[None]
        return t, q, ik_error, ~ok | bad, tuple(failure)

    def execute_joint_targets(
        self,
        time: ArrayLike,
        joint_pos: ArrayLike,
        *,
        ik_error: ArrayLike | None = None,
        failed: ArrayLike | None = None,
        failure: tuple[str, ...] | None = None,
        grip_close: Mapping[int, float] | None = None,
    ) -> Rollout:
        """Simulate joint-space setpoint trajectories (the part of :meth:`execute` after IK).

        Parameters
        ----------
        time : array_like, shape (G,)
            Grid times, s (start at 0, strictly increasing).
        joint_pos : array_like, shape (K, G, A, J)
            Joint setpoints at the grid times, rad, official convention;
            clipped to the joint limits (``J`` the rig's largest joint
            count; an arm with fewer joints has NaN padding, which is
            ignored).  The arms start at rest at
            ``joint_pos[:, 0]``.
        ik_error : array_like, shape (K,), optional
            Copied to the Rollout (default zeros).
        failed : array_like of bool, shape (K,), optional
            Samples already failed upstream (default none).
        failure : tuple of str, optional
            Their reasons.
        grip_close : mapping of int to float, optional
            When each arm's gripper starts closing, s (arm index -> time),
            instead of the scene's grasp times: arms not in it stay open (a
            replayed gripper timeline, :mod:`dereps.replay`).  In
            ``grasp_mode="weld"`` the welds switch on at these times too.
            Default: the scene's grasps (an arm closes at its earliest).

        Returns
        -------
        Rollout
        """
        t = np.asarray(time, dtype=float)
        q = np.asarray(joint_pos, dtype=float)
        L = self.layout
        if t.ndim != 1 or t.size < 2 or abs(t[0]) > 1e-12 or np.any(np.diff(t) <= 0):
            raise InvalidInputError("time must have shape (G,), G >= 2, start at 0, increase")
        J = L.max_joints
        if q.ndim != 4 or q.shape[1:] != (t.size, L.n_arms, J):
            raise InvalidInputError(
                f"joint_pos must have shape (K, {t.size}, {L.n_arms}, {J}), got {q.shape}"
            )
        if not np.all(self._all_finite(q)):
            raise InvalidInputError("joint_pos has non-finite entries")
        K, G = q.shape[:2]
        failed_ = np.zeros(K, bool) if failed is None else np.array(failed, dtype=bool).reshape(K)
        reasons = list(failure) if failure is not None else ["" for _ in range(K)]
        if len(reasons) != K:
            raise InvalidInputError(f"failure must have {K} entries, got {len(reasons)}")
        ik_err = np.zeros(K) if ik_error is None else np.asarray(ik_error, float).reshape(K)
        close_at = self._close_times(grip_close)
        lo, hi = self._q_range()
        q = np.clip(q, lo, hi)
        usage = command_usage(t, q, self.rig.command_limits)
        q_target = q
        if not L.unpadded:
            q_target = np.where(self._mask, q, np.nan)  # the record: NaN padding
            q = np.where(self._mask, q, 0.0)  # the simulation: padding ignored
        # beyond a speed or acceleration limit the stream is rate-limited (franka::limitRate)
        beyond = np.any(usage.usage[:, :, 1:3] > 1.0, axis=1)
        limited = beyond.any(axis=1)

        dt = self.timestep
        n_phys = int(round(t[-1] / dt)) + 1
        gidx = np.clip(np.rint(t / dt).astype(np.int64), 0, n_phys - 1)
        nsens = self.model.nsensordata
        weld = self.options.grasp_mode == "weld" and bool(L.weld_eq)
        nctrl = self.model.nu + (self.model.neq if weld else 0)
        per_sample = n_phys * (nctrl + nsens) * 8 + (self.model.nbuffer if weld else 0)
        chunk = int(max(self.config.nthread,
                        self.config.memory_budget_mb * 1e6 // max(per_sample, 1)))
        chunk = min(chunk, K)

        rec = np.empty((K, G, nsens))
        unstable = ["" for _ in range(K)]
        grip = self._gripper_schedule(n_phys, close_at)  # (n_phys, A) finger targets
        t_start = _time.perf_counter()
        pool = self._rollout_pool()
        for s in range(0, K, chunk):
            e = min(K, s + chunk)
            ctrl = self._controls(t, q[s:e], n_phys, grip, limited[s:e])
            state0 = self.initial_state(q[s:e, 0])
            models: Any = self.model
            spec = _CTRL
            if weld:
                models, eq_ctrl = self._weld_models(t, q[s:e], n_phys,
                                                    None if grip_close is None else close_at)
                ctrl = np.concatenate([ctrl, eq_ctrl], axis=-1)
                spec = _CTRL | _EQ
            sens = np.empty((e - s, n_phys, nsens))
            warm = np.zeros((e - s, self.model.nv))
            pool.rollout(models, self._datas, state0, np.ascontiguousarray(ctrl),
                         control_spec=spec, nstep=n_phys, initial_warmstart=warm,
                         sensordata=sens)
            for k in range(e - s):
                unstable[s + k] = self._check_stability(sens[k], gidx, rec[s + k])
        sim_time = _time.perf_counter() - t_start
        for k in range(K):
            if unstable[k]:
                failed_[k] = True
                reasons[k] = "; ".join(r for r in (reasons[k], unstable[k]) if r)

        ee_pos = rec[:, :, L.sens_tcp_pos]
        ee_quat = quat_normalize(rec[:, :, L.sens_tcp_quat])
        m = self._mask
        if L.unpadded:
            joint = rec[:, :, L.sens_joint_pos] + L.joint_offset
            joint_vel = rec[:, :, L.sens_joint_vel]
        else:
            joint = np.full((K, G, L.n_arms, J), np.nan)
            joint_vel = np.full((K, G, L.n_arms, J), np.nan)
            joint[:, :, m] = rec[:, :, L.sens_joint_pos[m]] + L.joint_offset[m]
            joint_vel[:, :, m] = rec[:, :, L.sens_joint_vel[m]]
        O = len(L.object_names)
        obj_pos = rec[:, :, L.sens_object_pos] if O else np.zeros((K, G, 0, 3))
        obj_quat = quat_normalize(rec[:, :, L.sens_object_quat]) if O else np.zeros((K, G, 0, 4))
        return Rollout(
            backend=self.name,
            time=t.copy(),
            ee_pos=ee_pos,
            ee_quat=ee_quat,
            joint_pos=joint,
            joint_vel=joint_vel,
            object_names=L.object_names,
            object_pos=obj_pos,
            object_quat=obj_quat,
            base_pos=rec[:, :, L.sens_base_pos],
            base_quat=quat_normalize(rec[:, :, L.sens_base_quat]),
            failed=failed_,
            failure=tuple(reasons),
            ik_error=ik_err,
            limit_usage=usage,
            info={
                "physics_steps": int(K * n_phys),
                "steps_per_sample": int(n_phys),
                "timestep_s": dt,
                "sim_wall_time_s": sim_time,
                "steps_per_second": K * n_phys / max(sim_time, 1e-12),
                "nthread": self.config.nthread,
                "chunk_size": chunk,
                "grasp_mode": self.options.grasp_mode,
                "finger_pos": rec[:, :, L.sens_finger_pos],
                "joint_target": q_target,
                "rate_limited": limited,
            },
        )

    # ------------------------------------------------------------------ controls

    def _close_times(self, grip_close: Mapping[int, float] | None) -> dict[int, float]:
        """Per-arm gripper close times, s: ``grip_close`` (validated) or the scene's earliest grasps."""
        if grip_close is None:
            first: dict[int, float] = {}
            for g in self.scene.grasps:  # an arm's gripper closes at its earliest grasp
                first[int(g.arm)] = min(float(g.time), first.get(int(g.arm), np.inf))
            return first
        if not isinstance(grip_close, Mapping):
            raise InvalidInputError(f"grip_close must map arm indices to times, got "
                                    f"{type(grip_close).__name__}")
        out: dict[int, float] = {}
        for arm, when in grip_close.items():
            if (isinstance(arm, bool) or not isinstance(arm, int | np.integer)
                    or not 0 <= arm < self.n_arms):
                raise InvalidInputError(f"grip_close: arm {arm!r} is not an arm index in "
                                        f"0..{self.n_arms - 1}")
            try:
                tc = float(when)
            except (TypeError, ValueError):
                raise InvalidInputError(f"grip_close: the time of arm {arm} must be a number of "
                                        f"seconds, got {when!r}") from None
            if not (np.isfinite(tc) and tc >= 0):
                raise InvalidInputError(f"grip_close: the time of arm {arm} must be finite and "
                                        f">= 0 s, got {when!r}")
            out[int(arm)] = tc
        return out

    def _gripper_schedule(self, n_phys: int, close_at: Mapping[int, float] | None = None
                          ) -> NDArray[np.float64]:
        """Finger position targets per physics step and arm, m, shape (n_phys, A).

        ``close_at``: arm -> time its gripper starts closing, s (default the
        scene's, :meth:`_close_times`); the other arms stay open.
        """
        dt = self.timestep
        ts = np.arange(n_phys) * dt
        out = np.full((n_phys, self.n_arms), FINGER_OPEN)
        close = self.options.gains.finger_close
        ramp = self.config.close_duration
        first = self._close_times(None) if close_at is None else close_at
        for arm, t_close in first.items():
            if ramp > 0:
                frac = np.clip((ts - t_close) / ramp, 0.0, 1.0)
            else:
                frac = (ts >= t_close).astype(float)
            out[:, arm] = FINGER_OPEN + frac * (close - FINGER_OPEN)
        return out

    def _controls(self, t: NDArray, q: NDArray, n_phys: int, grip: NDArray,
                  limited: NDArray | None = None) -> NDArray[np.float64]:
        """Per-step control vectors (Kc, n_phys, nu) of the joint servos and fingers.

        The setpoint streams of the samples ``limited`` (Kc,) bool are
        rate-limited to the rig's speed and acceleration limits
        (:func:`~dereps.sim.rate_limit.rate_limit`), as the real arm's
        controller would.

        The setpoint of physics step ``j`` is the reference at its start,
        ``t = j dt``: with the velocity setpoint and MuJoCo's semi-implicit
        integration this tracks a ramp with no lag (a setpoint at the end of
        the step leads by one step).  The feed-forward
        torque is the inverse dynamics of the reference at the grid points,
        interpolated linearly.
        """
        Kc, G, A, J = q.shape
        dt = self.timestep
        ts = np.minimum(np.arange(n_phys) * dt, t[-1])
        qa = q - self.layout.joint_offset  # asset angles
        flat = np.moveaxis(qa, 1, 0).reshape(G, -1)  # (G, Kc*A*J)
        if self.config.interpolation == "cubic" and G >= 3:
            from scipy.interpolate import CubicSpline

            spl = CubicSpline(t, flat, axis=0, bc_type="not-a-knot")
            pos = spl(ts)
            vel = spl(ts, 1)
            knot_vel, knot_acc = spl(t, 1), spl(t, 2)
        else:
            i = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, G - 2)
            w = ((ts - t[i]) / (t[i + 1] - t[i]))[:, None]
            pos = flat[i] * (1 - w) + flat[i + 1] * w
            vel = (flat[i + 1] - flat[i]) / (t[i + 1] - t[i])[:, None]
            knot_vel = np.gradient(flat, t, axis=0)
            knot_acc = np.zeros_like(flat)
        vel[ts >= t[-1]] = 0.0
        knot_vel[-1] = 0.0
        knot_acc[-1] = 0.0
        if limited is not None and limited.any():
            n_col = A * J
            ks = np.flatnonzero(limited)  # all limited samples in one pass over the steps
            cols = (ks[:, None] * n_col + np.arange(n_col)).ravel()
            p_lim, v_lim = rate_limit(pos[:, cols], dt, np.tile(self._qd_max.ravel(), ks.size),
                                      np.tile(self._qdd_max.ravel(), ks.size))
            pos[:, cols] = p_lim
            vel[:-1, cols] = v_lim[1:]  # the velocity over the step that starts here
            vel[-1, cols] = 0.0
        lo, hi = self._q_range()
        off = self.layout.joint_offset
        pos = np.clip(pos.reshape(n_phys, Kc, A, J), lo - off, hi - off)
        vel = vel.reshape(n_phys, Kc, A, J)
        L = self.layout
        if self.config.feedforward:
            tau = self._inverse_dynamics(
                np.moveaxis(qa, 1, 0), knot_vel.reshape(G, Kc, A, J), knot_acc.reshape(G, Kc, A, J)
            )  # (G, Kc, A, J)
            i = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, G - 2)
            w = ((ts - t[i]) / (t[i + 1] - t[i]))[:, None, None, None]
            ff = tau[i] * (1 - w) + tau[i + 1] * w
        else:
            ff = np.zeros_like(pos)
        ctrl = np.empty((Kc, n_phys, self.model.nu))
        if self._regular_ctrl:
            # ctrl of arm a = [q1, qd1, ff1, ..., q7, qd7, ff7, finger_l, finger_r]: one pass
            view = ctrl.reshape(Kc, n_phys, A, 3 * J + 2)
            arm = view[..., :3 * J].reshape(Kc, n_phys, A, J, 3)
            arm[..., 0] = np.moveaxis(pos, 0, 1)
            arm[..., 1] = np.moveaxis(vel, 0, 1)
            arm[..., 2] = np.moveaxis(ff, 0, 1)
            view[..., 3 * J:] = grip[None, :, :, None]
        else:
            m = self._mask
            ctrl[:, :, L.arm_ctrl_pos[m]] = np.moveaxis(pos, 0, 1)[:, :, m]
            ctrl[:, :, L.arm_ctrl_vel[m]] = np.moveaxis(vel, 0, 1)[:, :, m]
            ctrl[:, :, L.arm_ctrl_ff[m]] = np.moveaxis(ff, 0, 1)[:, :, m]
            ctrl[:, :, L.finger_ctrl] = grip[None, :, :, None]
        return ctrl

    def _inverse_dynamics(self, q: NDArray, qd: NDArray, qdd: NDArray) -> NDArray[np.float64]:
        """Joint torques (G, Kc, A, J) of the arms' reference motion (asset angles), N m (0 in the padding).

        ``mj_inverse`` on a copy of the model without constraints (no
        contacts, no limits): ``M qdd + c(q, qd)`` with gravity compensated
        by ``gravcomp`` as in the simulation.  Object, base and finger
        coordinates are held at their initial values.
        """
        if self._id_model is None or self._id_data is None:
            mid = copy.copy(self.model)
            mid.opt.disableflags |= (mujoco.mjtDisableBit.mjDSBL_CONSTRAINT.value
                                     | mujoco.mjtDisableBit.mjDSBL_CONTACT.value)
            self._id_model = mid
            self._id_data = mujoco.MjData(mid)
        m, d, L = self._id_model, self._id_data, self.layout
        G, Kc, A, J = q.shape
        mask = self._mask
        dof = L.arm_dof[mask]
        qpos_idx = L.arm_qpos[mask]
        n = dof.size
        tau = np.empty((G, Kc, n))
        q0 = self._template[1:1 + m.nq]
        qf = q[:, :, mask]
        qdf = qd[:, :, mask]
        qddf = qdd[:, :, mask]
        d.qpos[:] = q0
        d.qvel[:] = 0.0
        d.qacc[:] = 0.0
        for g in range(G):
            for k in range(Kc):
                d.qpos[qpos_idx] = qf[g, k]
                d.qvel[dof] = qdf[g, k]
                d.qacc[dof] = qddf[g, k]
                mujoco.mj_inverse(m, d)
                tau[g, k] = d.qfrc_inverse[dof]
        if n == A * J:
            return tau.reshape(G, Kc, A, J)
        out = np.zeros((G, Kc, A, J))
        out[:, :, mask] = tau
        return out

    def _weld_models(self, t: NDArray, q: NDArray, n_phys: int,
                     close_at: Mapping[int, float] | None = None) -> tuple[list, NDArray]:
        """Per-sample model copies with planned weld poses, and EQ_ACTIVE controls.

        ``close_at`` (arm -> s) overrides the grasps' times (an arm not in it gets no weld).
        """
        m, d, L = self.model, self._scratch, self.layout
        Kc = q.shape[0]
        dt = self.timestep
        ts = np.arange(n_phys) * dt
        models = []
        eq_ctrl = np.zeros((Kc, n_phys, m.neq))
        obj_index = {n: i for i, n in enumerate(L.object_names)}
        for k in range(Kc):
            mk = copy.copy(m)
            for g in self.scene.grasps:
                a = int(g.arm)
                if close_at is not None and a not in close_at:
                    continue
                t_grasp = float(g.time) if close_at is None else close_at[a]
                eq = L.weld_eq[(a, g.obj)]
                gi = int(np.argmin(np.abs(t - t_grasp)))
                d.qpos[:] = self._template[1:1 + m.nq]
                n = L.n_joints[a]
                d.qpos[L.arm_qpos[a, :n]] = q[k, gi, a, :n] - L.joint_offset[a, :n]
                mujoco.mj_kinematics(m, d)
                o = obj_index[g.obj]
                p_obj, q_obj = self._obj_init_pos[o], self._obj_init_quat[o]
                grasp_pt = p_obj + rotate(q_obj, np.asarray(g.point, dtype=float))
                if np.linalg.norm(d.site_xpos[L.tcp_site[a]] - grasp_pt) > g.tolerance:
                    continue  # planned TCP misses the grasp point: no attachment
                hb = L.hand_body[a]
                p_h, q_h = d.xpos[hb].copy(), d.xquat[hb].copy()
                rel_q = quat_multiply(quat_conjugate(q_h), q_obj)
                rel_p = rotate(quat_conjugate(q_h), p_obj - p_h)
                data = np.zeros(mujoco.mjNEQDATA)
                data[3:6] = rel_p
                data[6:10] = rel_q
                data[10] = 1.0
                mk.eq_data[eq] = data
                eq_ctrl[k, ts >= t_grasp, eq] = 1.0
            models.append(mk)
        return models, eq_ctrl

    # ------------------------------------------------------------------ checks

    def _check_stability(self, sens: NDArray, gidx: NDArray, out: NDArray) -> str:
        """Copy the grid records of one sample into ``out``; return a failure reason or ''."""
        L = self.layout
        dt = self.timestep
        n = sens.shape[0]
        bad = ~np.all(np.isfinite(sens), axis=1)
        clock = sens[:, L.sens_clock]
        bad |= np.abs(clock - np.arange(n) * dt) > 0.5 * dt
        speed = np.abs(sens[:, L.sens_joint_vel[self._mask]]).max(axis=1)
        bad |= ~(speed <= self.config.max_joint_speed)
        if len(L.object_names):
            travel = np.linalg.norm(sens[:, L.sens_object_pos] - self._obj_init_pos[None], axis=-1)
            bad |= ~(travel.max(axis=1) <= self.config.max_object_travel)
        if not bad.any():
            out[:] = sens[gidx]
            return ""
        first = int(np.argmax(bad))
        keep = max(first - 1, 0)
        idx = np.minimum(gidx, keep)
        out[:] = sens[idx]
        if first == 0 or not np.all(np.isfinite(out)):
            out[:] = np.nan_to_num(out)
        what = ("non-finite state" if not np.all(np.isfinite(sens[first])) else
                "MuJoCo reset the state (bad accelerations)"
                if abs(clock[first] - first * dt) > 0.5 * dt else
                f"joint speed {speed[first]:.3g} rad/s > {self.config.max_joint_speed}"
                if not speed[first] <= self.config.max_joint_speed else
                "an object left the workspace")
        return f"unstable physics at t = {first * dt:.3f} s: {what}"


def _same_layout(a: SceneLayout, b: SceneLayout) -> bool:
    for f in dataclasses.fields(SceneLayout):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


def _arm_limits(rig: Any, n_arms: int) -> tuple[Any, ...]:
    """One :class:`~dereps.robots.joint_limits.JointLimits` per arm (the rig's for Pandas)."""
    per_arm = getattr(rig, "arm_limits", None)
    if per_arm is not None:
        return tuple(per_arm)
    return (rig.limits,) * n_arms


def _padded_q_init(rig: Any, L: SceneLayout) -> NDArray[np.float64]:
    """The arms' initial postures, shape (A, J) rad, NaN padding."""
    out = np.full((L.n_arms, L.max_joints), np.nan)
    for a, arm in enumerate(rig.arms):
        q = np.asarray(arm.q_init, dtype=float)
        out[a, :q.size] = q
    return out
