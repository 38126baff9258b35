"""Rewards, metrics and success of a task, as pure functions of a Rollout.

Assembly, ``[reward] form = "eq34"`` (the paper's Eq. 34 as written)::

    r = -w * sum_targets || x_d - x_arm(t) ||^2

over the task's target points: each arm's grip point at ``t1`` and its
docking point at ``t2``.  The paper writes one docking point ``x_d^{t2}``
for both arms; two grippers cannot be at one point, so each arm has its own
docking point (the two points put the parts in their mated pose).

Assembly, ``form = "parts"`` (the default where two or more parts mate)::

    r = eq34 - sum_parts ( w_p * || e_rel ||^2 + w_theta * theta_rel^2 )

Eq. 34 scores the grippers, not the parts: a part that slipped in its
gripper, or was never carried, leaves Eq. 34 unchanged.  The added terms
score the parts themselves at ``t2``: ``e_rel`` is the error of a part's
position relative to the first part, in the first part's frame
(``R_1(t2)^T (p_i - p_1) - R_1(0)^T (d_i - d_1)``, with ``d`` the part
positions the docking points imply when each part keeps its initial
attitude), and ``theta_rel`` the geodesic angle between the parts' relative
orientation ``q_1^* q_i`` at ``t2`` and the mated one (the initial relative
orientation).  These are the ``part_relative_error_m`` and
``part_relative_angle_rad`` metrics (their maximum over the parts; with an
insertion axis, ``[mating] axis``, ``part_relative_error_m`` is the lateral
part of ``e_rel`` and ``part_insertion_error_m`` its axial part; with the
engaged length ``L`` too, ``[mating] engaged_length``, ``part_fit_m = d +
(L / 2) theta`` is the clearance the fit uses: lateral offset ``d`` plus the
tilt's shift at the ends of the engaged length; with the gap to the seat's
bottom, ``[mating] depth_gap``, a part deeper than the gap counts as at the
gap: it has bottomed out, and the solver's contact compliance is no depth
error), which the built-in assembly
tasks threshold with limits derived from the parts' clearance and
engagement length (see the task files).  ``w_p`` and
``w_theta`` are ``[reward] part_pos_weight`` (1/m^2) and
``part_angle_weight`` (1/rad^2).  With a single carried object (a capture:
nothing mates) the same terms score that object's own pose at ``t2``
against the pose its dock targets imply (``object_error_m``,
``object_angle_rad``, measured for every assembly).

Grasping, ``form = "board"`` (the default: Eq. 33 plus the board terms the task needs)::

    r = exp(-( w_att * (sum_a mean_t theta_a(t)^2 + mean_t phi(t)^2 + max_t phi(t)^2)
             + w * (sum_targets ||x_d - x_arm||^2 + ||x_goal - x_board(end)||^2
                    + sum_a mean_t ||s_a(t)||^2) ))

with ``t`` over the transport, where ``theta_a(t)`` is the geodesic angle
(docs/paper-notes.md: not a difference of Euler angles) between the desired board
attitude and the board attitude implied by arm ``a``'s end-effector (its
attitude at ``t`` composed with the arm-to-board rotation at the start of the
transport): the two terms of Eq. 33.  ``phi(t)`` is the measured attitude
error of the board itself (the ``attitude_*_rad`` metrics), a term the task
needs beyond Eq. 33: with real contacts (MuJoCo) the board rolls in the
grippers when they are at different heights although both end-effectors
stay level; its maximum is the success criterion.  ``s_a(t)`` is gripper
``a``'s slip: its TCP's displacement in the board's frame since the start
of the transport (``grip_slip_m`` is its largest norm), scored like a
position error, so a search that may move each hand on its own (the
task-shaped search space, :mod:`dereps.search_space`) is told that
straining or sliding the board costs.  ``form = "eq33"`` keeps
only the paper's terms:
``exp(-(w_att * sum_a mean_t theta_a(t)^2 + w * sum_targets ||x_d - x_arm||^2))``.

A board that slips in a gripper shows in ``grip_slip_m``: the largest
displacement, over the transport, of a gripper's TCP in the board's frame
from where it held the board at the start of the transport (any arm that
grasps the board).

Any number of arms ``A``: the sums run over every target point of every arm
(a three-arm assembly has grip and dock points for all three arms).

With ``base_penalty > 0`` (``[reward] base_attitude_weight``, free-floating
rigs) both rewards also subtract ``base_penalty * max_t angle(base(t),
base(0))^2``, the squared largest attitude change of the base body over the
rollout in rad (a reaction-aware skill).  It is zero for a fixed base (and on
the kinematic backend, which keeps the base fixed).

Joint limits, every task: the metrics ``joint_position_usage``,
``joint_speed_usage``, ``joint_accel_usage`` and ``joint_jerk_usage`` are
the largest fraction of the rig's joint limits the joint command uses
(:attr:`~dereps.sim.rollout.Rollout.limit_usage`; 1 is at the limit).
Every task thresholds them (at most 1; the built-in tasks keep a 10 %
margin), so a skill the real controller would refuse is never a success,
and both rewards add ``limit_weight * sum (usage - threshold)_+^2`` over
arms and kinds to their cost (``[reward] limit_weight``).

Samples the backend marks as failed get the lowest reward of the batch.

Metric names end in ``_m``, ``_rad`` or ``_usage``; success means every
metric named in the task's ``thresholds`` is at most its threshold.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dereps.errors import TaskFileError
from dereps.robots.joint_limits import KINDS, USAGE_METRICS
from dereps.rotations import (
    quat_align,
    quat_angle,
    quat_conjugate,
    quat_log,
    quat_multiply,
    quat_normalize,
    rotate,
)
from dereps.sim.rollout import Rollout
from dereps.tasks.spec import TaskSpec

__all__ = ["Evaluation", "evaluate", "metric_names", "interp_at", "part_errors", "object_errors", "grip_slip", "check_thresholds"]


@dataclass(frozen=True)
class Evaluation:
    """Rewards, metrics and success of a batch of rollouts.

    Attributes
    ----------
    rewards : ndarray, shape (K,)
    metrics : mapping of str to ndarray, shape (K,)
        SI units, names ending in ``_m`` or ``_rad``.
    success : ndarray of bool, shape (K,)
    residuals : ndarray, shape (K, R), optional
        The task's weighted error vector, whose squared norm is the cost the
        reward is a decreasing function of: ``reward = -|r|^2`` for an
        assembly, ``reward = exp(-|r|^2) - base penalty`` for a grasp (the
        module docstring lists the components).  Dimensionless; rows of
        failed samples are NaN.  A search that models the errors instead
        of the scalar reward (:class:`~dereps.search.gauss_newton.GaussNewton`)
        reads it; None where a reward is not of this form.
    """

    rewards: NDArray[np.float64]
    metrics: Mapping[str, NDArray[np.float64]]
    success: NDArray[np.bool_]
    residuals: NDArray[np.float64] | None = None

    def sample(self, k: int) -> dict[str, float]:
        """Metrics of sample ``k`` as plain floats."""
        return {name: float(v[k]) for name, v in self.metrics.items()}


def interp_at(time: NDArray[np.float64], values: NDArray[np.float64], t: float) -> NDArray[np.float64]:
    """Linear interpolation of ``values`` (K, G, ...) at time ``t`` (s) along axis 1."""
    i = int(np.clip(np.searchsorted(time, t) - 1, 0, time.size - 2))
    a = float(np.clip((t - time[i]) / (time[i + 1] - time[i]), 0.0, 1.0))
    return (1 - a) * values[:, i] + a * values[:, i + 1]


def metric_names(task: TaskSpec) -> tuple[str, ...]:
    """Names of the metrics :func:`evaluate` returns for ``task``."""
    labels = sorted({p.label for p in task.targets})
    names = [f"{lab}_error_m" for lab in labels]
    names += [f"{p.label}_error_arm{p.arm}_m" for p in task.targets]
    if task.kind == "assembly" and _docked_objects(task):
        names += ["object_error_m", "object_angle_rad"]
    if task.kind == "assembly" and _mating_pairs(task):
        names += ["part_relative_error_m", "part_relative_angle_rad"]
        if task.mating_axis is not None:
            names.append("part_insertion_error_m")
            if task.mating_length > 0:
                names.append("part_fit_m")
    if task.kind == "grasp":
        names += ["attitude_max_rad", "attitude_mean_rad", "goal_error_m", "grip_slip_m"]
    names += ["base_attitude_change_rad", "base_drift_m"]
    names += list(USAGE_METRICS.values())
    return tuple(dict.fromkeys(names))


def check_thresholds(task: TaskSpec) -> None:
    """Raise :class:`TaskFileError` if a threshold names no metric of the task."""
    valid = metric_names(task)
    for k in task.thresholds:
        if k not in valid:
            raise TaskFileError(f"thresholds.{k}: not a metric of this task; valid: {', '.join(valid)}")


@dataclass(frozen=True)
class _Part:
    """A part that mates: its desired pose at docking (its initial attitude kept)."""

    name: str
    pos: NDArray[np.float64]   # (3,) m, world frame, at t2
    quat: NDArray[np.float64]  # (4,) the initial attitude (w, x, y, z)


def _mating_pairs(task: TaskSpec) -> list[_Part]:
    """The parts that mate, one per distinct object, in grasp order.

    Fewer than two docked objects (:func:`_docked_objects`): nothing to mate
    (empty list).
    """
    parts = _docked_objects(task)
    return parts if len(parts) >= 2 else []


def _docked_objects(task: TaskSpec) -> list[_Part]:
    """Every object carried to a dock pose, one per distinct object, in grasp order.

    An object counts if an arm that grasps it has a dock target; an object
    held by several arms (a panel) appears once, through its first such arm.
    """
    objs = {o.name: o for o in task.scene.objects}
    out: list[_Part] = []
    for g in task.scene.grasps:
        if any(p.name == g.obj for p in out):
            continue
        dock = [p for p in task.targets if p.label == "dock" and p.arm == g.arm]
        if dock:
            o = objs[g.obj]
            # Object pose at docking if its attitude is kept: p_obj = x_tcp - R(q0) point
            out.append(_Part(g.obj, dock[0].pos - rotate(o.quat, g.point), np.asarray(o.quat, float)))
    return out


def _quat_at(time: NDArray[np.float64], q: NDArray[np.float64], t: float) -> NDArray[np.float64]:
    """Unit quaternions (K, 4) of ``q`` (K, G, 4) at time ``t``: normalised blend of the neighbours."""
    i = int(np.clip(np.searchsorted(time, t) - 1, 0, time.size - 2))
    a = float(np.clip((t - time[i]) / (time[i + 1] - time[i]), 0.0, 1.0))
    q1 = quat_align(q[:, i + 1], q[:, i])
    return quat_normalize((1 - a) * q[:, i] + a * q1)


def part_errors(task: TaskSpec, rollout: Rollout) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Relative position and angle errors of every mated part at t2 (the latest dock time).

    Parameters
    ----------
    task : TaskSpec
        An assembly task with at least two mating parts.
    rollout : Rollout

    Returns
    -------
    pos_err : ndarray, shape (K, P - 1, 3)
        ``R_1(t2)^T (p_i - p_1) - R_1(0)^T (d_i - d_1)`` for parts
        ``i = 2..P``, m, in the first part's frame (module docstring).
    angle_err : ndarray, shape (K, P - 1)
        Geodesic angle between ``q_1^* q_i`` at t2 and the mated relative
        orientation, rad.
    """
    parts = _mating_pairs(task)
    if not parts:
        raise TaskFileError(f"task {task.name!r} has fewer than two mating parts")
    time = rollout.time
    t2 = max(p.time for p in task.targets if p.label == "dock")
    first = parts[0]
    i1 = rollout.object_index(first.name)
    p1 = interp_at(time, rollout.object_pos[:, :, i1], t2)      # (K, 3)
    q1 = _quat_at(time, rollout.object_quat[:, :, i1], t2)      # (K, 4)
    pos_err, ang_err = [], []
    for part in parts[1:]:
        i = rollout.object_index(part.name)
        p = interp_at(time, rollout.object_pos[:, :, i], t2)
        q = _quat_at(time, rollout.object_quat[:, :, i], t2)
        rel = rotate(quat_conjugate(q1), p - p1)                 # part i in part 1's frame
        rel_d = rotate(quat_conjugate(first.quat), part.pos - first.pos)
        pos_err.append(rel - rel_d)
        mated = quat_multiply(quat_conjugate(first.quat), part.quat)
        ang_err.append(quat_angle(mated, quat_multiply(quat_conjugate(q1), q)))
    return np.stack(pos_err, axis=1), np.stack(ang_err, axis=1)


def _part_rotvecs(task: TaskSpec, rollout: Rollout) -> NDArray[np.float64]:
    """Rotation vectors (K, 3 (P - 1)) of the mated parts' relative-orientation errors at t2.

    Their norms are :func:`part_errors`' angles: ``log(mated^* q_1^* q_i)``.
    """
    parts = _mating_pairs(task)
    time = rollout.time
    t2 = max(p.time for p in task.targets if p.label == "dock")
    first = parts[0]
    q1 = _quat_at(time, rollout.object_quat[:, :, rollout.object_index(first.name)], t2)
    out = []
    for part in parts[1:]:
        q = _quat_at(time, rollout.object_quat[:, :, rollout.object_index(part.name)], t2)
        mated = quat_multiply(quat_conjugate(first.quat), part.quat)
        out.append(quat_log(quat_multiply(quat_conjugate(mated), quat_multiply(quat_conjugate(q1), q))))
    return np.concatenate(out, axis=1)


def _object_error_vectors(task: TaskSpec, rollout: Rollout) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position errors (K, 3 P), m, and rotation-vector errors (K, 3 P), rad, of the docked objects at t2.

    Their norms are :func:`object_errors`' distances and angles.
    """
    time = rollout.time
    t2 = max(p.time for p in task.targets if p.label == "dock")
    pos, rot = [], []
    for part in _docked_objects(task):
        i = rollout.object_index(part.name)
        pos.append(interp_at(time, rollout.object_pos[:, :, i], t2) - part.pos)
        q = _quat_at(time, rollout.object_quat[:, :, i], t2)
        rot.append(quat_log(quat_multiply(quat_conjugate(part.quat), q)))
    return np.concatenate(pos, axis=1), np.concatenate(rot, axis=1)


def object_errors(task: TaskSpec, rollout: Rollout) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position and angle errors of every docked object at t2 against the pose its dock targets imply.

    Returns
    -------
    pos_err, angle_err : ndarray, shape (K, P)
        ``||p_i(t2) - d_i||`` (m) and the geodesic angle between ``q_i(t2)``
        and the object's initial attitude (rad), for the ``P`` docked objects.
    """
    parts = _docked_objects(task)
    if not parts:
        raise TaskFileError(f"task {task.name!r} carries no object to a dock target")
    time = rollout.time
    t2 = max(p.time for p in task.targets if p.label == "dock")
    pos_err, ang_err = [], []
    for part in parts:
        i = rollout.object_index(part.name)
        pos_err.append(np.linalg.norm(interp_at(time, rollout.object_pos[:, :, i], t2) - part.pos, axis=-1))
        ang_err.append(quat_angle(part.quat, _quat_at(time, rollout.object_quat[:, :, i], t2)))
    return np.stack(pos_err, axis=1), np.stack(ang_err, axis=1)


def grip_slip(task: TaskSpec, rollout: Rollout) -> NDArray[np.float64]:
    """Largest slip of any gripper on the carried object over the transport, m, shape (K,).

    The TCP of every arm that grasps the attitude object, expressed in the
    object's frame, against where it was at the start of the transport.
    """
    return _largest_slip(_slip_vectors(task, rollout), rollout.n_samples)


def _largest_slip(slips: list[NDArray[np.float64]], K: int) -> NDArray[np.float64]:
    """Largest norm over arms and transport steps of :func:`_slip_vectors`' output, m, (K,)."""
    slip = np.zeros(K)
    for d in slips:
        slip = np.maximum(slip, np.linalg.norm(d, axis=-1).max(axis=1))
    return slip


def _slip_vectors(task: TaskSpec, rollout: Rollout) -> list[NDArray[np.float64]]:
    """Each gripping arm's TCP displacement in the carried object's frame, m, (K, G_t, 3) each.

    Over the transport (``[attitude]`` window), from where the TCP held the
    object at the window's first step.
    """
    att = task.attitude
    if att is None:
        raise TaskFileError(f"task {task.name!r} has no [attitude] (no carried object)")
    time = rollout.time
    mask = (time >= att.start) & (time <= att.end)
    oi = rollout.object_index(att.object)
    p = rollout.object_pos[:, mask, oi]        # (K, G_t, 3)
    q_inv = quat_conjugate(rollout.object_quat[:, mask, oi])
    out = []
    for a in sorted({g.arm for g in task.scene.grasps if g.obj == att.object}):
        local = rotate(q_inv, rollout.ee_pos[:, mask, a] - p)  # (K, G_t, 3) TCP in the object frame
        out.append(local - local[:, :1])
    return out


def _limit_terms(
    task: TaskSpec, rollout: Rollout, metrics: dict[str, NDArray[np.float64]]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The joint-limit metrics (into ``metrics``), their cost (K,) and residuals (K, 4 A).

    Each kind's usage (:attr:`Rollout.limit_usage`, per arm) above its
    threshold costs ``limit_weight * excess^2``: the search is pushed back
    inside the limits (with the thresholds' margin) before a command the
    real controller would refuse can pay.
    """
    K, A = rollout.n_samples, rollout.n_arms
    usage = (np.zeros((K, A, len(KINDS))) if rollout.limit_usage is None
             else np.asarray(rollout.limit_usage.usage, dtype=float))
    bound = np.array([task.thresholds.get(USAGE_METRICS[k], 1.0) for k in KINDS])
    for c, kind in enumerate(KINDS):
        metrics[USAGE_METRICS[kind]] = usage[:, :, c].max(axis=1)
    excess = np.maximum(usage - bound, 0.0)  # (K, A, 4)
    cost = task.limit_weight * np.sum(excess**2, axis=(1, 2))
    return cost, np.sqrt(task.limit_weight) * excess.reshape(K, -1)


def evaluate(task: TaskSpec, rollout: Rollout) -> Evaluation:
    """Rewards, metrics and success of every sample of ``rollout`` under ``task``."""
    time = rollout.time
    K = rollout.n_samples
    metrics: dict[str, NDArray[np.float64]] = {}
    sq = np.zeros(K)
    res: list[NDArray[np.float64]] = []  # (K, n) blocks of the error vector
    by_label: dict[str, list[NDArray[np.float64]]] = {}
    sq_dock = np.zeros(K)
    dock_res: list[NDArray[np.float64]] = []
    for p in task.targets:
        x = interp_at(time, rollout.ee_pos[:, :, p.arm], p.time)  # (K, 3)
        (dock_res if p.label == "dock" else res).append(np.sqrt(task.reward_rate) * (x - p.pos))
        e = np.linalg.norm(x - p.pos, axis=-1)
        sq += e**2  # Eq. (34) terms
        if p.label == "dock":
            sq_dock += e**2
        metrics[f"{p.label}_error_arm{p.arm}_m"] = np.maximum(
            metrics.get(f"{p.label}_error_arm{p.arm}_m", 0.0), e
        )
        by_label.setdefault(p.label, []).append(e)
    for lab, es in by_label.items():
        metrics[f"{lab}_error_m"] = np.max(es, axis=0)

    # base reaction (free-floating rigs; zero for a fixed base)
    base_ang = quat_angle(rollout.base_quat[:, :1], rollout.base_quat)  # (K, G)
    metrics["base_attitude_change_rad"] = base_ang.max(axis=1)
    metrics["base_drift_m"] = np.linalg.norm(rollout.base_pos - rollout.base_pos[:, :1], axis=-1).max(axis=1)
    penalty = task.base_penalty * metrics["base_attitude_change_rad"] ** 2  # reaction-aware term
    penalty_res = np.sqrt(task.base_penalty) * metrics["base_attitude_change_rad"][:, None]
    limit_cost, limit_res = _limit_terms(task, rollout, metrics)

    if task.kind == "assembly":
        cost = task.reward_rate * sq  # Eq. (34)
        placed = task.reward_form == "parts" and bool(_mating_pairs(task))
        if not placed:
            res += dock_res
        if _docked_objects(task):
            obj_pos, obj_ang = object_errors(task, rollout)
            metrics["object_error_m"] = obj_pos.max(axis=1)
            metrics["object_angle_rad"] = obj_ang.max(axis=1)
            if task.reward_form == "parts" and not _mating_pairs(task):
                # one carried object (a capture): its own pose is what must be right
                cost = cost + np.sum(task.part_pos_weight * obj_pos**2
                                     + task.part_angle_weight * obj_ang**2, axis=1)
                vec, rot = _object_error_vectors(task, rollout)
                res += [np.sqrt(task.part_pos_weight) * vec, np.sqrt(task.part_angle_weight) * rot]
        if _mating_pairs(task):
            # the parts themselves at t2: largest error of any part relative to the first
            err, ang_err = part_errors(task, rollout)  # (K, P-1, 3), (K, P-1)
            if task.mating_axis is None:
                metrics["part_relative_error_m"] = np.linalg.norm(err, axis=-1).max(axis=1)
            else:  # lateral (against the clearance) and axial (the insertion depth)
                axial = err @ task.mating_axis
                lateral = err - axial[..., None] * task.mating_axis
                metrics["part_relative_error_m"] = np.linalg.norm(lateral, axis=-1).max(axis=1)
                depth = np.abs(axial)
                if task.mating_depth_gap > 0:  # deeper than the seat's bottom: bottomed out
                    depth = np.where(axial > task.mating_depth_gap, task.mating_depth_gap, depth)
                metrics["part_insertion_error_m"] = depth.max(axis=1)
                if task.mating_length > 0:  # the clearance the parts use: d + (L/2) theta
                    fit = np.linalg.norm(lateral, axis=-1) + 0.5 * task.mating_length * ang_err
                    metrics["part_fit_m"] = fit.max(axis=1)
            metrics["part_relative_angle_rad"] = ang_err.max(axis=1)
            if placed:
                # the parts where the docking points put them, instead of the grippers there
                vec, _ = _object_error_vectors(task, rollout)
                cost = cost - task.reward_rate * sq_dock + task.reward_rate * np.sum(vec**2, axis=1)
                cost = cost + np.sum(task.part_pos_weight * np.sum(err**2, axis=-1)
                                     + task.part_angle_weight * ang_err**2, axis=1)
                res += [np.sqrt(task.reward_rate) * vec, np.sqrt(task.part_pos_weight) * err.reshape(K, -1),
                        np.sqrt(task.part_angle_weight) * _part_rotvecs(task, rollout)]
        rewards = -cost - penalty - limit_cost
        res += [penalty_res, limit_res]
    else:
        att = task.attitude
        assert att is not None  # guaranteed by parse_task
        mask = (time >= att.start) & (time <= att.end)
        oi = rollout.object_index(att.object)
        obj_q = rollout.object_quat[:, :, oi]  # (K, G, 4)
        dev = quat_angle(att.quat, obj_q[:, mask])  # (K, G_t)
        metrics["attitude_max_rad"] = dev.max(axis=1)
        metrics["attitude_mean_rad"] = dev.mean(axis=1)
        goal = interp_at(time, rollout.object_pos[:, :, oi], att.end)
        metrics["goal_error_m"] = np.linalg.norm(goal - att.goal, axis=-1)
        # Eq. (33): attitude implied by each arm vs the desired attitude
        i0 = int(np.argmax(mask))
        n_t = int(mask.sum())
        q_d_inv = quat_conjugate(att.quat)
        theta_sq = np.zeros(K)
        for a in range(rollout.n_arms):
            ee = rollout.ee_quat[:, :, a]
            rel = quat_multiply(quat_conjugate(ee[:, i0]), obj_q[:, i0])  # arm -> board at start
            implied = quat_multiply(ee[:, mask], rel[:, None])
            theta_sq += np.mean(quat_angle(att.quat, implied) ** 2, axis=1)
            res.append(np.sqrt(att.rate / n_t) * quat_log(quat_multiply(q_d_inv, implied)).reshape(K, -1))
        slips = _slip_vectors(task, rollout)
        metrics["grip_slip_m"] = _largest_slip(slips, K)
        if task.reward_form == "eq33":
            expo = att.rate * theta_sq + task.reward_rate * sq + limit_cost  # Eq. (33)
        else:
            # The board itself: with real contacts it rolls in the grippers when they
            # are at different heights, which the end-effector attitudes do not show.
            theta_sq += np.mean(dev**2, axis=1) + metrics["attitude_max_rad"] ** 2
            # The grips: a TCP that moves on the board over the transport (slips, or
            # strains the board against the other gripper) is scored like a position error.
            slip_sq = sum((np.mean(np.sum(d**2, axis=-1), axis=1) for d in slips), np.zeros(K))
            expo = (att.rate * theta_sq + limit_cost
                    + task.reward_rate * (sq + metrics["goal_error_m"] ** 2 + slip_sq))
            board = quat_log(quat_multiply(q_d_inv, obj_q[:, mask]))  # (K, G_t, 3)
            worst = board[np.arange(K), np.argmax(dev, axis=1)]       # (K, 3) at the largest tilt
            res += [np.sqrt(att.rate / n_t) * board.reshape(K, -1), np.sqrt(att.rate) * worst,
                    np.sqrt(task.reward_rate) * (goal - att.goal)]
            res += [np.sqrt(task.reward_rate / n_t) * d.reshape(K, -1) for d in slips]
        rewards = np.exp(-expo) - penalty  # Eq. (33)
        res += [penalty_res, limit_res]

    failed = np.asarray(rollout.failed, dtype=bool)
    if failed.any() and (~failed).any():
        rewards = np.where(failed, rewards[~failed].min(), rewards)
    success = np.ones(K, dtype=bool)
    for name, limit in task.thresholds.items():
        success &= metrics[name] <= limit
    success &= ~failed
    residuals = np.concatenate(res, axis=1)
    residuals[failed] = np.nan
    return Evaluation(rewards, metrics, success, residuals)
