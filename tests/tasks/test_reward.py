"""Rewards and metrics on hand-made rollouts with known answers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dereps.rotations import quat_conjugate, quat_from_axis_angle, rotate
from dereps.sim.rollout import Rollout
from dereps.tasks.reward import evaluate, interp_at
from dereps.tasks.spec import load_task


def _rollout(task, K: int = 3) -> Rollout:
    """Every arm exactly at its targets at the target times; objects at their docked poses."""
    t = task.time
    G, A = t.size, task.n_arms
    ee = np.zeros((K, G, A, 3))
    for p in task.targets:
        ee[:, :, p.arm] = np.where(np.abs(t - p.time)[None, :, None] < 1e-9, p.pos, ee[:, :, p.arm])
    # make the targets hit by interpolation: hold each target over the neighbouring steps
    for p in task.targets:
        i = np.searchsorted(t, p.time)
        ee[:, max(i - 1, 0) : i + 1, p.arm] = p.pos
    names = task.scene.object_names
    O = len(names)
    obj_pos = np.zeros((K, G, O, 3))
    obj_quat = np.tile([1.0, 0, 0, 0], (K, G, O, 1))
    for o, obj in enumerate(task.scene.objects):
        obj_pos[:, :, o] = obj.pos
        # an assembly part sits where its gripper's dock target puts it (identity attitudes)
        for g in task.scene.grasps:
            dock = [p for p in task.targets if p.label == "dock" and p.arm == g.arm]
            if g.obj == obj.name and dock:
                obj_pos[:, :, o] = dock[0].pos - g.point
    quat = np.tile([0.0, 1, 0, 0], (K, G, A, 1))
    return Rollout(
        backend="test", time=t, ee_pos=ee, ee_quat=quat, joint_pos=np.zeros((K, G, A, 7)),
        joint_vel=np.zeros((K, G, A, 7)), object_names=names, object_pos=obj_pos,
        object_quat=obj_quat, base_pos=np.zeros((K, G, 3)), base_quat=np.tile([1.0, 0, 0, 0], (K, G, 1)),
        failed=np.zeros(K, bool), failure=("",) * K, ik_error=np.zeros(K),
    )


def test_interp_at_linear() -> None:
    t = np.array([0.0, 1.0, 2.0])
    v = np.array([[[0.0], [10.0], [30.0]]])
    assert interp_at(t, v, 1.5)[0, 0] == pytest.approx(20.0)
    assert interp_at(t, v, -1.0)[0, 0] == pytest.approx(0.0)
    assert interp_at(t, v, 5.0)[0, 0] == pytest.approx(30.0)


def test_assembly_perfect_then_offset() -> None:
    task = load_task("assembly")
    ro = _rollout(task)
    ev = evaluate(task, ro)
    np.testing.assert_allclose(ev.rewards, 0.0, atol=1e-12)
    assert ev.metrics["grip_error_m"].max() < 1e-12
    # move arm 1 by 3 mm at every step of sample 1: Eq. 34 = -w * 2 * (3e-3)^2 (grip + dock)
    ee = ro.ee_pos.copy()
    ee[1, :, 1, 2] += 3e-3
    ev = evaluate(task, Rollout(**{**ro.__dict__, "ee_pos": ee}))
    # form "parts" scores the parts at t2, not the grippers: only the grip term sees it
    assert ev.rewards[1] == pytest.approx(-task.reward_rate * 9e-6, rel=1e-9)
    ev34 = evaluate(dataclasses.replace(task, reward_form="eq34"), Rollout(**{**ro.__dict__, "ee_pos": ee}))
    assert ev34.rewards[1] == pytest.approx(-task.reward_rate * 2 * 9e-6, rel=1e-9)
    assert ev.metrics["dock_error_arm1_m"][1] == pytest.approx(3e-3)
    assert ev.metrics["dock_error_m"][1] == pytest.approx(3e-3)
    assert ev.metrics["dock_error_arm0_m"][1] == pytest.approx(0.0, abs=1e-12)
    assert not ev.success[1] and ev.success[0]


def _with(ro: Rollout, **arrays: np.ndarray) -> Rollout:
    return Rollout(**{**ro.__dict__, **arrays})


def test_a_part_that_was_not_carried_is_not_a_success() -> None:
    """The grippers at every target (Eq. 34 perfect), the protrusion left where it lay."""
    task = load_task("assembly")
    ro = _rollout(task, K=2)
    pos = ro.object_pos.copy()
    pi = ro.object_index("protrusion")
    pos[1, :, pi] = next(o.pos for o in task.scene.objects if o.name == "protrusion")
    ev = evaluate(task, _with(ro, object_pos=pos))
    assert ev.metrics["dock_error_m"][1] < 1e-12 and ev.metrics["grip_error_m"][1] < 1e-12
    assert ev.metrics["part_relative_error_m"][1] > 0.1
    assert ev.success[0] and not ev.success[1]
    assert ev.rewards[0] == pytest.approx(0.0, abs=1e-12) and ev.rewards[1] < -1.0
    # the paper's Eq. 34 does not see it, but success still does
    eq34 = dataclasses.replace(task, reward_form="eq34")
    ev34 = evaluate(eq34, _with(ro, object_pos=pos))
    np.testing.assert_allclose(ev34.rewards, 0.0, atol=1e-12)
    assert not ev34.success[1]


@pytest.mark.parametrize("angle, ok", [(0.04, True), (0.06, False)])
def test_a_tilted_part_fails_beyond_the_angle_limit(angle: float, ok: bool) -> None:
    """Centred, the peg fits up to a tilt of 2c/L = 51 mrad (c = 1 mm, L = 39 mm)."""
    task = load_task("assembly")
    assert task.thresholds["part_fit_m"] == pytest.approx(1e-3)
    assert task.mating_length == pytest.approx(0.039)
    ro = _rollout(task, K=1)
    q = ro.object_quat.copy()
    q[0, :, ro.object_index("protrusion")] = quat_from_axis_angle([0.0, 0.0, 1.0], angle)
    ev = evaluate(task, _with(ro, object_quat=q))
    assert ev.metrics["part_relative_angle_rad"][0] == pytest.approx(angle, rel=1e-9)
    assert ev.metrics["part_fit_m"][0] == pytest.approx(0.5 * 0.039 * angle, rel=1e-9)
    assert bool(ev.success[0]) is ok
    w = task.part_angle_weight
    assert ev.rewards[0] == pytest.approx(-w * angle**2, rel=1e-9)


def test_offset_and_tilt_that_fit_alone_fail_together() -> None:
    """0.6 mm off-centre and 30 mrad tilted: each fits, both use 1.185 mm > c = 1 mm."""
    task = load_task("assembly")
    ro = _rollout(task, K=3)
    pi = ro.object_index("protrusion")
    pos, q = ro.object_pos.copy(), ro.object_quat.copy()
    pos[0, :, pi] += [6e-4, 0.0, 0.0]                      # lateral only (x is across the slot)
    q[1, :, pi] = quat_from_axis_angle([0.0, 0.0, 1.0], 0.03)  # tilt only
    pos[2, :, pi] += [6e-4, 0.0, 0.0]                      # both
    q[2, :, pi] = quat_from_axis_angle([0.0, 0.0, 1.0], 0.03)
    ev = evaluate(task, _with(ro, object_pos=pos, object_quat=q))
    np.testing.assert_allclose(ev.metrics["part_fit_m"], [6e-4, 5.85e-4, 1.185e-3], rtol=1e-6)
    assert ev.success.tolist() == [True, True, False]


def test_residuals_square_to_the_cost() -> None:
    """Assembly: |r|^2 = -reward; grasp: exp(-|r|^2) = reward (no base penalty)."""
    rng = np.random.default_rng(3)
    for name in ("assembly", "space_assembly3", "space_capture4", "grasp"):
        task = load_task(name)
        ro = _rollout(task, K=4)
        ee = ro.ee_pos + rng.normal(0.0, 2e-3, ro.ee_pos.shape)
        pos = ro.object_pos + rng.normal(0.0, 1e-3, ro.object_pos.shape)
        q = quat_from_axis_angle(rng.normal(size=ro.object_quat.shape[:-1] + (3,)), rng.uniform(0, 0.05, ro.object_quat.shape[:-1]))
        ev = evaluate(task, _with(ro, ee_pos=ee, object_pos=pos, object_quat=q))
        cost = np.sum(ev.residuals**2, axis=1)
        if task.kind == "assembly":
            np.testing.assert_allclose(cost, -ev.rewards, rtol=1e-10)
        else:
            np.testing.assert_allclose(np.exp(-cost), ev.rewards, rtol=1e-10)
        assert np.all(cost > 0)


def test_residuals_of_failed_samples_are_nan() -> None:
    task = load_task("assembly")
    ro = _rollout(task, K=3)
    ev = evaluate(task, _with(ro, failed=np.array([False, True, False]), failure=("", "ik", "")))
    assert np.isnan(ev.residuals[1]).all() and np.isfinite(ev.residuals[[0, 2]]).all()


def test_parts_moved_together_are_still_mated() -> None:
    """Relative pose: the pair turned and shifted as one rigid body keeps zero part errors."""
    task = load_task("assembly")
    ro = _rollout(task, K=1)
    q = quat_from_axis_angle([0.3, -0.5, 0.8], 0.2)
    pos, quat = ro.object_pos.copy(), ro.object_quat.copy()
    pivot = pos[0, 0, 0].copy()
    for o in range(pos.shape[2]):
        pos[0, :, o] = pivot + rotate(q, pos[0, :, o] - pivot) + np.array([0.01, -0.02, 0.03])
        quat[0, :, o] = q
    ev = evaluate(task, _with(ro, object_pos=pos, object_quat=quat))
    assert ev.metrics["part_relative_error_m"][0] == pytest.approx(0.0, abs=1e-12)
    assert ev.metrics["part_relative_angle_rad"][0] == pytest.approx(0.0, abs=1e-7)


def test_space_assembly_thresholds_the_part_in_its_socket() -> None:
    task = load_task("space_assembly3")
    ro = _rollout(task, K=2)
    pos = ro.object_pos.copy()
    pos[1, :, ro.object_index("part")] += np.array([0.0, 1.2e-3, 0.0])  # 1.2 mm sideways: into the wall
    ev = evaluate(task, _with(ro, object_pos=pos))
    assert ev.metrics["part_relative_error_m"][1] == pytest.approx(1.2e-3, rel=1e-9)
    assert ev.success[0] and not ev.success[1]


def test_assembly_part_relative_error() -> None:
    task = load_task("assembly")
    ro = _rollout(task, K=1)
    # put the parts in their mated pose at t2 (groove TCP target minus grasp point)
    pos = ro.object_pos.copy()
    gi, pi = ro.object_index("groove"), ro.object_index("protrusion")
    dock = {p.arm: p.pos for p in task.targets if p.label == "dock"}
    pos[:, :, gi] = dock[0] - np.array([0.0, 0.03, 0.0])
    pos[:, :, pi] = dock[1] - np.array([0.0, -0.02, 0.0]) + np.array([0.0, 0.0, 4e-3])
    ev = evaluate(task, Rollout(**{**ro.__dict__, "object_pos": pos}))
    assert ev.metrics["part_relative_error_m"][0] == pytest.approx(4e-3, rel=1e-9)


def test_failed_sample_gets_batch_minimum() -> None:
    task = load_task("assembly")
    ro = _rollout(task)
    ee = ro.ee_pos.copy()
    ee[0] += 1e-3
    ro2 = Rollout(**{**ro.__dict__, "ee_pos": ee, "failed": np.array([False, False, True]),
                     "failure": ("", "", "ik")})
    ev = evaluate(task, ro2)
    assert ev.rewards[2] == pytest.approx(ev.rewards[0])
    assert not ev.success[2]


def test_grasp_attitude_geodesic() -> None:
    task = load_task("grasp")
    ro = _rollout(task, K=2)
    att = task.attitude
    oq = ro.object_quat.copy()
    op = ro.object_pos.copy()
    op[:, :, 0] = att.goal
    tilt = quat_from_axis_angle([1.0, 0.0, 0.0], 2e-3)
    mask = (ro.time >= att.start) & (ro.time <= att.end)
    oq[1, mask, 0] = tilt
    ev = evaluate(task, Rollout(**{**ro.__dict__, "object_quat": oq, "object_pos": op}))
    assert ev.metrics["attitude_max_rad"][0] == pytest.approx(0.0, abs=1e-12)
    assert ev.metrics["attitude_max_rad"][1] == pytest.approx(2e-3, rel=1e-6)
    assert ev.metrics["goal_error_m"][0] == pytest.approx(0.0, abs=1e-12)
    assert ev.rewards[0] == pytest.approx(1.0)  # Eq. 33 with zero errors
    assert ev.success[0] and not ev.success[1]
    # tilted from the start of the transport: both arm-implied attitudes (Eq. 33)
    # and the board's own mean-square and max terms are 2 mrad
    th = 2e-3
    grasp_sq = sum(float(np.sum((interp_at(ro.time, ro.ee_pos[:, :, p.arm], p.time)[1] - p.pos) ** 2))
                   for p in task.targets)
    assert grasp_sq == pytest.approx(0.0, abs=1e-20)
    assert ev.rewards[1] == pytest.approx(np.exp(-att.rate * (2 * th**2 + th**2 + th**2)), rel=1e-9)


def test_grasp_reward_sees_a_board_that_rolls_in_level_grippers() -> None:
    """With real contacts the board can roll while both end-effectors stay level."""
    task = load_task("grasp")
    ro = _rollout(task, K=2)
    att = task.attitude
    op = ro.object_pos.copy()
    op[:, :, 0] = att.goal
    oq = ro.object_quat.copy()
    mask = (ro.time >= att.start) & (ro.time <= att.end)
    late = mask & (ro.time > 0.5 * (att.start + att.end))  # rolls half-way through
    th = 3e-3
    oq[1, late, 0] = quat_from_axis_angle([1.0, 0.0, 0.0], th)
    ev = evaluate(task, Rollout(**{**ro.__dict__, "object_quat": oq, "object_pos": op}))
    frac = late.sum() / mask.sum()
    assert ev.metrics["attitude_max_rad"][1] == pytest.approx(th, rel=1e-6)
    assert ev.metrics["attitude_mean_rad"][1] == pytest.approx(frac * th, rel=1e-6)
    # end-effector terms are zero (level, and the board was level at the start); the
    # grippers, which did not turn, are displaced in the board's frame: a slip
    slip_sq = 0.0
    for a in (0, 1):
        local = rotate(quat_conjugate(oq[1, mask, 0]), ro.ee_pos[1, mask, a] - op[1, mask, 0])
        slip_sq += float(np.mean(np.sum((local - local[0]) ** 2, axis=-1)))
    assert slip_sq > 0
    expected = np.exp(-att.rate * (frac * th**2 + th**2) - task.reward_rate * slip_sq)
    assert ev.rewards[1] == pytest.approx(expected, rel=1e-9)
    assert ev.rewards[1] < ev.rewards[0] == pytest.approx(1.0)
    assert not ev.success[1]


@pytest.mark.parametrize("slip, ok", [(3e-3, True), (8e-3, False)])
def test_a_board_that_slips_in_one_gripper_fails(slip: float, ok: bool) -> None:
    """The board stays level and reaches its goal, but slides along one gripper during the transport."""
    task = load_task("grasp")
    ro = _rollout(task, K=1)
    att = task.attitude
    op = ro.object_pos.copy()
    op[:, :, 0] = att.goal
    ee = ro.ee_pos.copy()
    mask = (ro.time >= att.start) & (ro.time <= att.end)
    ramp = np.clip((ro.time - att.start) / (att.end - att.start), 0.0, 1.0)
    ee[0, mask, 0] = att.goal + np.array([0.0, 0.17, 0.0])  # the grasp targets at t1 stay hit
    ee[0, mask, 1] = att.goal + np.array([0.0, -0.17, 0.0])
    ee[0, mask, 1, 1] += slip * ramp[mask]  # arm 1's TCP slides toward the middle of the board
    ev = evaluate(task, _with(ro, object_pos=op, ee_pos=ee))
    moved = slip * (ramp[mask][-1] - ramp[mask][0])  # from the first transport step on
    assert ev.metrics["grip_slip_m"][0] == pytest.approx(moved, rel=1e-9)
    assert ev.metrics["attitude_max_rad"][0] == pytest.approx(0.0, abs=1e-12)
    assert bool(ev.success[0]) is ok
    # the reward scores the slip like a position error: w * mean_t |d(t)|^2
    ee_held = ee.copy()
    ee_held[0, mask, 1, 1] -= slip * ramp[mask]
    held = evaluate(task, _with(ro, object_pos=op, ee_pos=ee_held))
    d = slip * (ramp[mask] - ramp[mask][0])
    assert held.metrics["grip_slip_m"][0] == pytest.approx(0.0, abs=1e-12)
    assert ev.rewards[0] / held.rewards[0] == pytest.approx(np.exp(-task.reward_rate * np.mean(d**2)), rel=1e-9)


def test_grasp_eq33_form_keeps_only_the_papers_terms() -> None:
    task = dataclasses.replace(load_task("grasp"), reward_form="eq33")
    ro = _rollout(task, K=1)
    att = task.attitude
    oq = ro.object_quat.copy()
    late = (ro.time > 0.5 * (att.start + att.end)) & (ro.time <= att.end)
    oq[0, late, 0] = quat_from_axis_angle([1.0, 0.0, 0.0], 3e-3)  # the board rolls in level grippers
    ev = evaluate(task, _with(ro, object_quat=oq))
    assert ev.metrics["attitude_max_rad"][0] == pytest.approx(3e-3, rel=1e-6)
    assert ev.rewards[0] == pytest.approx(1.0, abs=1e-12)  # Eq. 33 sees level grippers only
    assert not ev.success[0]


def test_base_metrics() -> None:
    task = load_task("assembly")
    ro = _rollout(task, K=1)
    bq = ro.base_quat.copy()
    bq[0, -1] = quat_from_axis_angle([0.0, 0.0, 1.0], 0.01)
    bp = ro.base_pos.copy()
    bp[0, 5] = [0.0, 0.002, 0.0]
    ev = evaluate(task, Rollout(**{**ro.__dict__, "base_quat": bq, "base_pos": bp}))
    assert ev.metrics["base_attitude_change_rad"][0] == pytest.approx(0.01, rel=1e-6)
    assert ev.metrics["base_drift_m"][0] == pytest.approx(0.002)


def test_a_capture_whose_panel_was_left_floating_is_not_a_success() -> None:
    """space_capture4: nothing mates, so the panel's own pose at t2 is thresholded."""
    task = load_task("space_capture4")
    assert {"object_error_m", "object_angle_rad"} <= set(task.thresholds)
    ro = _rollout(task, K=3)
    pos, quat = ro.object_pos.copy(), ro.object_quat.copy()
    pi = ro.object_index("panel")
    pos[1, :, pi] = task.scene.objects[0].pos                          # never captured
    quat[2, :, pi] = quat_from_axis_angle([0.0, 1.0, 0.0], 0.03)       # captured, turned 30 mrad
    ev = evaluate(task, _with(ro, object_pos=pos, object_quat=quat))
    assert ev.metrics["dock_error_m"].max() < 1e-12  # the grippers are all where Eq. 34 wants them
    assert ev.metrics["object_error_m"][1] > 0.05
    assert ev.metrics["object_angle_rad"][2] == pytest.approx(0.03, rel=1e-9)
    assert ev.success.tolist() == [True, False, False]
    assert ev.rewards[0] == pytest.approx(0.0, abs=1e-12) and ev.rewards[1] < ev.rewards[2] < 0.0


@pytest.mark.parametrize(("offset", "ok"), [
    ([0.0, 8e-4, 0.0], True),    # 0.8 mm deeper along the insertion axis: still short of the bottom
    ([0.0, -1.5e-3, 0.0], False),  # 1.5 mm shallower: beyond the 1 mm depth limit
    ([6e-4, 0.0, 0.0], True),    # 0.6 mm sideways: within the 1 mm clearance
    ([0.0, 0.0, 1.1e-3], False),  # 1.1 mm sideways: into the wall
    ([3e-4, 5e-4, -3e-4], True),
])
def test_the_insertion_axis_splits_depth_from_lateral_offset(offset: list[float], ok: bool) -> None:
    task = load_task("assembly")
    np.testing.assert_allclose(task.mating_axis, [0.0, 1.0, 0.0])
    ro = _rollout(task, K=1)
    pos = ro.object_pos.copy()
    pos[0, :, ro.object_index("protrusion")] += np.asarray(offset)  # the groove's frame is the world's here
    ev = evaluate(task, _with(ro, object_pos=pos))
    dx, dy, dz = offset
    assert ev.metrics["part_relative_error_m"][0] == pytest.approx(np.hypot(dx, dz), abs=1e-12)
    assert ev.metrics["part_insertion_error_m"][0] == pytest.approx(abs(dy), abs=1e-12)
    assert bool(ev.success[0]) is ok
    # the reward sees the whole offset
    # the parts relative to each other, and the moved part against where its dock puts it
    w = task.part_pos_weight + task.reward_rate
    assert ev.rewards[0] == pytest.approx(-w * (dx**2 + dy**2 + dz**2), rel=1e-9)


def _with_usage(ro: Rollout, usage: np.ndarray) -> Rollout:
    """``ro`` with a joint command that used ``usage`` (K, A, 4) of the limits."""
    from dereps.robots.joint_limits import LimitUsage

    z = np.zeros(usage.shape)
    return _with(ro, limit_usage=LimitUsage(usage=usage, joint=z.astype(np.int64), time=z, value=z))


@pytest.mark.parametrize("name", ["assembly", "grasp", "space_assembly3"])
def test_a_command_beyond_a_limit_threshold_costs_and_is_not_a_success(name: str) -> None:
    """Usage within the thresholds costs nothing; beyond, limit_weight * excess^2 per arm
    and kind, in the reward and in the residuals, and the sample is not a success."""
    task = load_task(name)
    assert task.thresholds["joint_speed_usage"] == 0.9  # the built-ins' 10 % margin
    ro = _rollout(task, K=3)
    A = task.n_arms
    usage = np.full((3, A, 4), 0.5)
    usage[1, 0, 1] = 0.95  # 0.05 beyond the speed threshold
    usage[2, A - 1, 2] = 1.2  # 0.3 beyond the acceleration threshold (and beyond the limit)
    base = evaluate(task, ro)
    ev = evaluate(task, _with_usage(ro, usage))
    assert ev.metrics["joint_speed_usage"].tolist() == [0.5, 0.95, 0.5]
    assert ev.metrics["joint_accel_usage"].tolist() == [0.5, 0.5, 1.2]
    np.testing.assert_array_equal(ev.success, [base.success[0], False, False])
    extra = task.limit_weight * np.array([0.0, 0.05**2, 0.3**2])
    if task.kind == "assembly":
        np.testing.assert_allclose(base.rewards - ev.rewards, extra, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.sum(ev.residuals**2, 1), -ev.rewards, rtol=1e-10)
    else:
        np.testing.assert_allclose(ev.rewards, base.rewards * np.exp(-extra), rtol=1e-9)
    # a rollout without a joint command (limit_usage None) reports zero usage
    assert base.metrics["joint_jerk_usage"].tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("depth, ok, metric", [
    (-0.0009, True, 0.0009),   # 0.9 mm short of docked: engaged, within the 1 mm threshold
    (-0.0011, False, 0.0011),  # 1.1 mm short: too shallow
    (0.0009, True, 0.0009),    # 0.9 mm deeper: still above the bottom
    (0.00101, True, 0.001),    # on the bottom, 10 um of contact compliance: bottomed out, a fit
    (0.003, True, 0.001),      # (a solver's penetration of any size reads as the bottom)
])
def test_a_part_on_the_bottom_of_its_seat_counts_as_fully_inserted(depth: float, ok: bool,
                                                                  metric: float) -> None:
    task = load_task("assembly")
    assert task.mating_depth_gap == 0.001
    ro = _rollout(task, K=1)
    o = ro.object_index("protrusion")
    pos = ro.object_pos.copy()
    pos[:, :, o] += depth * task.mating_axis  # the groove keeps its identity attitude
    ev = evaluate(task, _with(ro, object_pos=pos))
    assert ev.metrics["part_insertion_error_m"][0] == pytest.approx(metric, abs=1e-12)
    assert (ev.metrics["part_insertion_error_m"][0] <= task.thresholds["part_insertion_error_m"]) == ok
