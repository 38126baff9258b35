"""Tests of the kinematic backend (dereps.sim.kinematic) and the backend registry."""

from __future__ import annotations

import numpy as np
import pytest

from dereps.errors import ConfigError, InvalidInputError, UnknownNameError
from dereps.robots import Rig
from dereps.robots.panda import Q_HOME, Q_MAX, Q_MIN, QD_MAX, QDD_MAX
from dereps.rotations import (
    quat_angle,
    quat_conjugate,
    quat_exp,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
)
from dereps.sim.backend import BACKENDS, Backend, make_backend, validate_command
from dereps.sim.kinematic import KinematicBackend, fit_rigid_grasp
from dereps.sim.rollout import PoseCommand, Rollout
from dereps.sim.scene import BoxObject, Grasp, Scene

RIG = Rig.dual_panda()
P0, Q0 = RIG.initial_tcp()  # (2, 3), (2, 4): TCPs at (0.307, +-0.35, 0.487), pointing down


def box(name: str, pos, quat=(1.0, 0, 0, 0)) -> BoxObject:
    return BoxObject(
        name,
        np.asarray(pos, float),
        np.asarray(quat, float),
        ((np.zeros(3), np.full(3, 0.02)),),
        mass=0.1,
    )


def ramp_command(K: int, G: int, duration: float, delta, *, t_start: float = 0.0) -> PoseCommand:
    """TCPs move rest-to-rest by ``delta`` (K|1, A, 3) m from the home pose, after ``t_start``."""
    t = np.linspace(0.0, duration, G)
    u = np.clip((t - t_start) / (duration - t_start), 0.0, 1.0)
    s = 0.5 * (1.0 - np.cos(np.pi * u))  # smooth 0 -> 1
    delta = np.broadcast_to(np.asarray(delta, float), (K, 2, 3))
    pos = P0 + s[None, :, None, None] * delta[:, None]
    quat = np.broadcast_to(Q0, (K, G, 2, 4)).copy()
    return PoseCommand(t, pos, quat)


def random_command(rng: np.random.Generator, K: int, G: int, duration: float = 2.0) -> PoseCommand:
    """Smooth random TCP trajectories within ~8 cm / 0.3 rad of the home poses."""
    t = np.linspace(0.0, duration, G)
    ph = rng.uniform(0, 2 * np.pi, (K, 1, 2, 6))
    w = 2 * np.pi * rng.uniform(0.2, 0.5, (K, 1, 2, 6))
    s = np.sin(w * t[None, :, None, None] + ph) - np.sin(ph)
    pos = P0 + 0.04 * s[..., :3]
    quat = quat_multiply(quat_exp(0.15 * s[..., 3:]), Q0)
    return PoseCommand(t, pos, quat)


# --------------------------------------------------------------------------- record


def test_rollout_record_shapes_and_fixed_base() -> None:
    scene = Scene(objects=(box("a", [0.5, 0.0, 0.2]), box("b", [0.5, 0.1, 0.2])))
    be = KinematicBackend(RIG, scene)
    cmd = random_command(np.random.default_rng(0), K=3, G=25)
    ro = be.execute(cmd)
    assert isinstance(ro, Rollout) and ro.backend == "kinematic"
    K, G, A, O = 3, 25, 2, 2
    assert ro.ee_pos.shape == (K, G, A, 3) and ro.ee_quat.shape == (K, G, A, 4)
    assert ro.joint_pos.shape == ro.joint_vel.shape == (K, G, A, 7)
    assert ro.object_names == ("a", "b")
    assert ro.object_pos.shape == (K, G, O, 3) and ro.object_quat.shape == (K, G, O, 4)
    assert ro.base_pos.shape == (K, G, 3) and ro.base_quat.shape == (K, G, 4)
    assert ro.failed.shape == (K,) and ro.failed.dtype == bool and not ro.failed.any()
    assert ro.failure == ("", "", "")
    assert ro.ik_error.shape == (K,) and np.all(ro.ik_error < 1e-3)
    np.testing.assert_array_equal(ro.time, cmd.time)
    np.testing.assert_allclose(ro.base_pos, 0.0)
    np.testing.assert_allclose(ro.base_quat, np.broadcast_to([1.0, 0, 0, 0], (K, G, 4)))
    # ungripped objects stay put
    np.testing.assert_allclose(ro.object_pos[:, :, 1], np.broadcast_to([0.5, 0.1, 0.2], (K, G, 3)))
    # achieved poses are FK of achieved joints, quaternions in the commanded hemisphere
    p, q = RIG.fk(ro.joint_pos)
    np.testing.assert_allclose(ro.ee_pos, p, atol=1e-12)
    assert np.all(np.sum(ro.ee_quat * cmd.quat, axis=-1) >= 0)
    assert ro.info["joint_target"].shape == (K, G, A, 7)
    assert ro.n_samples == K and ro.n_arms == A


def test_execute_is_deterministic() -> None:
    scene = Scene(objects=(box("a", P0[0]),), grasps=(Grasp(0, "a", 0.5, np.zeros(3)),))
    be = KinematicBackend(RIG, scene)
    cmd = random_command(np.random.default_rng(1), K=4, G=30)
    a, b = be.execute(cmd), be.execute(cmd)
    for name in (
        "ee_pos",
        "ee_quat",
        "joint_pos",
        "joint_vel",
        "object_pos",
        "object_quat",
        "base_pos",
        "base_quat",
        "failed",
        "ik_error",
    ):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.failure == b.failure


def test_sample_results_do_not_depend_on_the_batch() -> None:
    be = KinematicBackend(RIG, Scene())
    cmd = random_command(np.random.default_rng(2), K=5, G=30)
    full = be.execute(cmd)
    one = be.execute(PoseCommand(cmd.time, cmd.pos[2:3], cmd.quat[2:3]))
    np.testing.assert_allclose(one.joint_pos[0], full.joint_pos[2], atol=1e-12)


# --------------------------------------------------------------------------- tracking


def tcp_error(ro: Rollout, cmd: PoseCommand) -> float:
    return float(np.max(np.linalg.norm(ro.ee_pos - cmd.pos, axis=-1)))


def test_slow_commands_are_tracked_and_fast_ones_lag() -> None:
    be = KinematicBackend(RIG, Scene(), tau=0.05)
    delta = [[0.05, 0.0, -0.05], [0.0, -0.05, 0.05]]
    slow = ramp_command(1, 100, 10.0, delta)  # peak TCP speed ~ 0.011 m/s
    fast = ramp_command(1, 100, 0.3, delta)  # peak TCP speed ~ 0.37 m/s
    err_slow = tcp_error(be.execute(slow), slow)
    err_fast = tcp_error(be.execute(fast), fast)
    assert err_slow < 1e-3  # lag ~ speed * tau ~ 0.6 mm
    assert err_fast > 5e-3
    assert err_fast > 10 * err_slow
    # a longer time constant lags more
    assert tcp_error(KinematicBackend(RIG, Scene(), tau=0.2).execute(slow), slow) > err_slow


def test_first_order_lag_is_exact_without_saturation() -> None:
    be = KinematicBackend(RIG, Scene(), tau=0.05, substeps=3)
    t = np.linspace(0.0, 0.5, 26)  # dt = 0.02 s
    target = np.tile(Q_HOME, (26, 1))
    target[1:] += 1e-3  # a small step: no velocity/acceleration saturation
    q, qd = be.track(t, target)
    err = target[-1] - q
    # after the ramp to the first grid step the reference is constant:
    # e(t + dt) = e(t) exp(-dt / tau) exactly
    np.testing.assert_allclose(err[2:12] / err[1:11], np.exp(-0.02 / 0.05), rtol=1e-7)
    assert np.all(np.diff(q[:, 0]) >= 0) and np.all(q[:, 0] <= target[-1, 0])  # no overshoot
    np.testing.assert_allclose(q[0], Q_HOME)
    np.testing.assert_allclose(qd[0], 0.0)


@pytest.mark.parametrize("substeps", [1, 4])
def test_velocity_and_acceleration_limits_hold(substeps: int) -> None:
    rng = np.random.default_rng(3)
    be = KinematicBackend(RIG, Scene(), tau=0.02, substeps=substeps)
    G, dt = 60, 0.05
    t = np.arange(G) * dt
    # violent targets: random jumps anywhere in the joint range, including the limits
    target = rng.uniform(Q_MIN, Q_MAX, (8, G, 7))
    target[:, ::7] = np.where(rng.random((8, 1, 7)) < 0.5, Q_MIN, Q_MAX)
    q, qd = be.track(t, target)
    assert np.all(q >= Q_MIN) and np.all(q <= Q_MAX)
    assert np.all(np.abs(qd) <= QD_MAX * (1 + 1e-12))
    # over one grid step (substeps steps of h = dt / substeps) |d qd| <= QDD_MAX * dt
    assert np.all(np.abs(np.diff(qd, axis=1)) <= QDD_MAX * dt * (1 + 1e-9))
    # the joints really saturate (the targets are out of reach)
    assert np.max(np.abs(qd) / QD_MAX) > 0.99


def test_execute_respects_limits_for_a_jumpy_command() -> None:
    rng = np.random.default_rng(4)
    be = KinematicBackend(RIG, Scene(), tau=0.01)
    cmd = random_command(rng, K=4, G=40, duration=0.4)
    pos = cmd.pos.copy()
    pos[:, 20:] += np.array([0.1, 0.0, -0.1])  # a 14 cm jump of every TCP at t = 0.2 s
    cmd = PoseCommand(cmd.time, pos, cmd.quat)
    ro = be.execute(cmd)
    assert np.all(ro.joint_pos >= Q_MIN) and np.all(ro.joint_pos <= Q_MAX)
    assert np.all(np.abs(ro.joint_vel) <= QD_MAX * (1 + 1e-12))
    dt = np.diff(cmd.time)[0]
    assert np.all(np.abs(np.diff(ro.joint_vel, axis=1)) <= QDD_MAX * dt * (1 + 1e-9))
    # the jump cannot be followed instantly
    assert np.max(np.linalg.norm(ro.ee_pos[:, 20] - pos[:, 20], axis=-1)) > 0.05


# --------------------------------------------------------------------------- grasps


def relative_pose(ro: Rollout, arm: int, obj: int):
    """Object pose in the TCP frame over time: (K, G, 3), (K, G, 4)."""
    R = quat_to_matrix(ro.ee_quat[:, :, arm])
    p = np.einsum("kgji,kgj->kgi", R, ro.object_pos[:, :, obj] - ro.ee_pos[:, :, arm])
    q = quat_multiply(quat_conjugate(ro.ee_quat[:, :, arm]), ro.object_quat[:, :, obj])
    return p, q


def test_grasp_attaches_within_tolerance_and_not_otherwise() -> None:
    t_grasp = 1.0
    near = P0[0] + np.array([0.005, 0.0, 0.0])  # 5 mm from the home TCP: within 2 cm
    far = P0[0] + np.array([0.05, 0.0, 0.0])  # 5 cm: out of tolerance
    quat_obj = quat_exp([0.0, 0.0, 0.3])
    scene = Scene(
        objects=(box("near", near, quat_obj), box("far", far)),
        grasps=(
            Grasp(0, "near", t_grasp, np.zeros(3), 0.02),
            Grasp(0, "far", t_grasp, np.zeros(3), 0.02),
        ),
    )
    be = KinematicBackend(RIG, scene)
    # arm 0 rests until t = 1.2 s, then lifts by 10 cm and turns; arm 1 stays
    cmd = ramp_command(2, 60, 4.0, [[0.0, 0.0, 0.1], [0.0, 0.0, 0.0]], t_start=1.2)
    quat = cmd.quat.copy()
    turn = np.clip((cmd.time - 1.2) / 2.8, 0, 1)[None, :, None] * np.array([0.0, 0.0, 0.4])
    quat[:, :, 0] = quat_multiply(quat_exp(turn), quat[:, :, 0])
    cmd = PoseCommand(cmd.time, cmd.pos, quat)
    ro = be.execute(cmd)
    gs = int(np.searchsorted(cmd.time, t_grasp))
    assert ro.info["grasped"].tolist() == [[True, False], [True, False]]
    np.testing.assert_allclose(ro.info["grasp_distance_m"][:, 1], 0.05, atol=2e-3)
    # before the grasp and when not gripped: at rest at the initial pose
    np.testing.assert_allclose(ro.object_pos[:, :gs, 0], np.broadcast_to(near, (2, gs, 3)))
    np.testing.assert_allclose(ro.object_pos[:, :, 1], np.broadcast_to(far, (2, 60, 3)))
    # after the grasp the object moved with the TCP ...
    assert np.all(ro.object_pos[:, -1, 0, 2] - near[2] > 0.09)
    # ... rigidly: the TCP-to-object transform is frozen from the grasp step on
    p_rel, q_rel = relative_pose(ro, 0, 0)
    np.testing.assert_allclose(
        p_rel[:, gs:], np.broadcast_to(p_rel[:, gs : gs + 1], p_rel[:, gs:].shape), atol=1e-12
    )
    np.testing.assert_allclose(
        np.abs(np.sum(q_rel[:, gs:] * q_rel[:, gs : gs + 1], axis=-1)), 1.0, atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.norm(p_rel[:, gs], axis=-1), 0.005, atol=2e-3)


def test_grasp_after_the_last_step_never_attaches() -> None:
    scene = Scene(objects=(box("a", P0[0]),), grasps=(Grasp(0, "a", 99.0, np.zeros(3)),))
    ro = KinematicBackend(RIG, scene).execute(ramp_command(1, 20, 2.0, [[0, 0, 0.1], [0, 0, 0]]))
    assert not ro.info["grasped"].any() and np.isnan(ro.info["grasp_distance_m"]).all()
    np.testing.assert_allclose(ro.object_pos[0, :, 0], np.broadcast_to(P0[0], (20, 3)))


def test_two_arm_grasp_follows_the_fitted_pose() -> None:
    centre = 0.5 * (P0[0] + P0[1])  # a bar between the two home TCPs
    half = 0.5 * (P0[0] - P0[1])
    scene = Scene(
        objects=(box("bar", centre),),
        grasps=(Grasp(0, "bar", 0.0, half, 0.01), Grasp(1, "bar", 0.0, -half, 0.01)),
    )
    be = KinematicBackend(RIG, scene)
    # both arms lift by 10 cm: the bar is lifted without strain
    lift = ramp_command(1, 40, 4.0, [[0.0, 0.0, 0.1], [0.0, 0.0, 0.1]])
    ro = be.execute(lift)
    assert ro.info["grasped"].all()
    np.testing.assert_allclose(ro.object_pos[0, -1, 0], centre + [0, 0, 0.1], atol=1e-3)
    assert ro.info["grasp_strain_m"][0, 0] < 1e-9
    # the arms pull apart by 5 cm each: the bar stays at the mean, the strain shows it
    pull = ramp_command(1, 40, 4.0, [[0.0, 0.05, 0.0], [0.0, -0.05, 0.0]])
    ro = be.execute(pull)
    np.testing.assert_allclose(ro.object_pos[0, :, 0], np.broadcast_to(centre, (40, 3)), atol=1e-3)
    np.testing.assert_allclose(ro.info["grasp_strain_m"][0, 0], 0.05, atol=1e-3)


@pytest.mark.parametrize("dz", [0.0, 0.34e-3, 3e-3, -10e-3])
def test_two_arm_grasp_pitches_with_the_height_difference(dz: float) -> None:
    """A rigid bar held at both ends tilts by atan(dz / span) when one end is lifted by dz."""
    centre = 0.5 * (P0[0] + P0[1])
    half = 0.5 * (P0[0] - P0[1])
    span = float(np.linalg.norm(P0[0] - P0[1]))
    scene = Scene(
        objects=(box("bar", centre),),
        grasps=(Grasp(0, "bar", 0.0, half, 0.01), Grasp(1, "bar", 0.0, -half, 0.01)),
    )
    lift = ramp_command(1, 40, 4.0, [[0.0, 0.0, 0.1 + dz], [0.0, 0.0, 0.1]])
    ro = KinematicBackend(RIG, scene).execute(lift)
    achieved_dz = ro.ee_pos[0, -1, 0, 2] - ro.ee_pos[0, -1, 1, 2]
    tilt = quat_angle(np.array([1.0, 0.0, 0.0, 0.0]), ro.object_quat[0, -1, 0])
    # the grippers stay level, so only the grasp points' lever arm tilts the bar
    # (the 2 cm orientation points of each grip resist it by (2 cm / span)^2 ~ 1 %)
    expected = np.arctan(abs(achieved_dz) / span)
    np.testing.assert_allclose(tilt, expected, rtol=0.02, atol=1e-7)
    # the bar's centre stays midway between the grippers
    np.testing.assert_allclose(ro.object_pos[0, -1, 0], ro.ee_pos[0, -1].mean(axis=0), atol=1e-3)


def test_rigid_fit_recovers_a_consistent_pose_exactly() -> None:
    """Grips that agree on one pose give that pose (fit residual at round-off)."""
    rng = np.random.default_rng(3)
    k, G, A = 4, 5, 3
    p_true = rng.normal(size=(k, G, 3))
    q_true = quat_normalize(rng.normal(size=(k, G, 4)))
    rel_p = rng.normal(scale=0.2, size=(k, A, 3))
    rel_q = quat_normalize(rng.normal(size=(k, A, 4)))
    p_imp = np.repeat(p_true[:, :, None], A, axis=2)
    q_imp = np.repeat(q_true[:, :, None], A, axis=2)
    gripping = np.ones((k, A), dtype=bool)
    gripping[0, 2] = False
    pos, quat = fit_rigid_grasp(p_imp, q_imp, rel_p, rel_q, gripping)
    np.testing.assert_allclose(pos, p_true, atol=1e-12)
    np.testing.assert_allclose(quat_angle(quat, q_true), 0.0, atol=1e-7)


# --------------------------------------------------------------------------- failures


def test_ik_failure_is_flagged_per_sample() -> None:
    cmd = ramp_command(3, 20, 2.0, [[0.0, 0.0, 0.05], [0.0, 0.0, 0.05]])
    pos = cmd.pos.copy()
    pos[1, 10:, 1] = [2.0, 0.0, 0.5]  # arm 1 of sample 1: out of reach
    ro = KinematicBackend(RIG, Scene()).execute(PoseCommand(cmd.time, pos, cmd.quat))
    assert ro.failed.tolist() == [False, True, False]
    assert ro.failure[0] == "" and ro.failure[1].startswith("IK failed")
    assert ro.ik_error[1] > 1.0 and ro.ik_error[0] < 1e-3
    assert np.all(np.isfinite(ro.joint_pos)) and np.all(np.isfinite(ro.ee_pos))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"time": np.linspace(0.1, 1.0, 10)}, "start at 0"),
        ({"time": np.r_[0.0, 0.2, 0.1, np.linspace(0.3, 1.0, 7)]}, "increase"),
        ({"time": np.zeros((10, 1))}, "shape"),
        ({"time": np.array([0.0])}, "G >= 2"),
        ({"pos": np.zeros((2, 10, 3, 3))}, "pos must have shape"),
        ({"pos": np.zeros((2, 9, 2, 3))}, "pos must have shape"),
        ({"quat": np.ones((2, 10, 2, 3))}, "quat must have shape"),
        ({"pos": np.full((2, 10, 2, 3), np.nan)}, "NaN"),
        ({"quat": np.zeros((2, 10, 2, 4))}, "zero quaternion"),
    ],
)
def test_invalid_commands_are_rejected(change, match) -> None:
    base = {
        "time": np.linspace(0, 1.0, 10),
        "pos": np.zeros((2, 10, 2, 3)),
        "quat": np.ones((2, 10, 2, 4)),
    }
    base.update(change)
    cmd = PoseCommand(**base)
    with pytest.raises(InvalidInputError, match=match):
        validate_command(cmd, 2)
    with pytest.raises(InvalidInputError, match=match):
        KinematicBackend(RIG, Scene()).execute(cmd)


def test_constructor_validation() -> None:
    with pytest.raises(ConfigError):
        KinematicBackend(RIG, Scene(), tau=0.0)
    with pytest.raises(ConfigError):
        KinematicBackend(RIG, Scene(), substeps=0)
    with pytest.raises(UnknownNameError, match="ghost"):
        KinematicBackend(RIG, Scene(grasps=(Grasp(0, "ghost", 1.0, np.zeros(3)),)))
    scene = Scene(objects=(box("a", [0.5, 0, 0.2]),), grasps=(Grasp(2, "a", 1.0, np.zeros(3)),))
    with pytest.raises(ConfigError, match="out of range"):
        KinematicBackend(RIG, scene)
    with pytest.raises(ConfigError):
        KinematicBackend("not a rig", Scene())  # type: ignore[arg-type]


# --------------------------------------------------------------------------- registry


def test_registry_and_protocol() -> None:
    assert BACKENDS == ("kinematic", "mujoco")
    be = make_backend("kinematic", RIG, Scene(), tau=0.1, substeps=2)
    assert isinstance(be, KinematicBackend) and isinstance(be, Backend)
    assert be.name == "kinematic" and be.tau == 0.1 and be.substeps == 2
    with pytest.raises(UnknownNameError, match="kinematic, mujoco"):
        make_backend("bullet", RIG, Scene())


def test_space_rig_runs_with_a_fixed_base_record() -> None:
    rig = Rig.space(3)
    p0, q0 = rig.initial_tcp()
    G = 20
    t = np.linspace(0, 2.0, G)
    s = 0.5 * (1 - np.cos(np.pi * t / 2.0))
    pos = np.broadcast_to(p0 + s[:, None, None] * np.array([0.05, 0.0, 0.0]), (2, G, 3, 3))
    cmd = PoseCommand(t, pos, np.broadcast_to(q0, (2, G, 3, 4)).copy())
    ro = KinematicBackend(rig, Scene()).execute(cmd)
    assert ro.ee_pos.shape == (2, G, 3, 3) and not ro.failed.any()
    np.testing.assert_allclose(ro.base_pos, np.zeros((2, G, 3)))
    assert tcp_error(ro, cmd) < 5e-3
