"""The kinematic backend on a mixed rig (a Panda and a UR5e), and the backends that refuse one.

Each arm is solved by its own IK and tracked within its own limits; the
rollout's joint arrays carry NaN padding beyond the UR5e's 6 joints; the
limit usage is measured against each arm's limits; an arm of a mixed rig
moves exactly as it does alone.  The step-based stepper builds Pandas only
and refuses the rig (the MuJoCo scene builds it:
``tests/sim/mujoco/test_model_arm.py``).  Seeded, explicit tolerances.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from dereps.errors import BackendError, ConfigError, InvalidInputError  # noqa: E402
from dereps.robots import ArmMount, Rig  # noqa: E402
from dereps.robots.arms import builtin_arm  # noqa: E402
from dereps.rotations import quat_angle, quat_exp, quat_multiply  # noqa: E402
from dereps.sim.kinematic import KinematicBackend, padded_limits  # noqa: E402
from dereps.sim.rollout import PoseCommand  # noqa: E402
from dereps.sim.scene import BoxObject, Grasp, Scene  # noqa: E402

UR_HOME = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
TRACK_TOL = 1e-9  # relative slack of the speed and acceleration bounds (rounding)


@pytest.fixture(scope="module")
def ur5e():
    try:
        return builtin_arm("ur5e", tcp_offset=([0.0, 0.0, 0.15], [0.0, 0.0, 0.0, 1.0]))
    except BackendError as exc:  # robosuite's model files not installed
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def rig(ur5e) -> Rig:
    return Rig((ArmMount("arm0", [0.0, 0.35, 0.0], [1, 0, 0, 0]),
                ArmMount("arm1", [0.0, -0.35, 0.0], [1, 0, 0, 0], q_init=UR_HOME, model=ur5e)))


def command(rig: Rig, rng: np.random.Generator, K: int, G: int, duration: float,
            amp: float = 0.04) -> PoseCommand:
    """Smooth random TCP trajectories from the start poses (within ``amp`` m, 3.75 amp rad)."""
    t = np.linspace(0.0, duration, G)
    p0, q0 = rig.initial_tcp()
    A = rig.n_arms
    ph = rng.uniform(0, 2 * np.pi, (K, 1, A, 6))
    w = 2 * np.pi * rng.uniform(0.2, 0.5, (K, 1, A, 6))
    s = np.sin(w * t[None, :, None, None] + ph) - np.sin(ph)
    return PoseCommand(t, p0 + amp * s[..., :3], quat_multiply(quat_exp(3.75 * amp * s[..., 3:]), q0))


def assert_within_each_arms_limits(rig: Rig, t: np.ndarray, q: np.ndarray, qd: np.ndarray) -> None:
    """q, qd (K, G, A, J): every arm inside its range, speed and acceleration limits."""
    dt = float(np.diff(t)[0])
    for a, lim in enumerate(rig.arm_limits):
        qa, va = rig.arm_joints(q, a), rig.arm_joints(qd, a)
        assert np.all(qa >= lim.q_min) and np.all(qa <= lim.q_max)
        assert np.all(np.abs(va) <= lim.qd_max * (1 + TRACK_TOL))
        assert np.all(np.abs(np.diff(va, axis=1)) <= lim.qdd_max * dt * (1 + TRACK_TOL))


def test_a_mixed_rig_tracks_a_command_within_each_arms_limits(rig: Rig) -> None:
    cmd = command(rig, np.random.default_rng(0), K=4, G=60, duration=3.0)
    ro = KinematicBackend(rig, Scene()).execute(cmd)
    assert ro.joint_pos.shape == (4, 60, 2, 7) and ro.joint_vel.shape == (4, 60, 2, 7)
    assert not ro.failed.any() and ro.ik_error.max() < 1e-3
    assert np.all(np.isnan(ro.joint_pos[..., 1, 6])) and np.all(np.isnan(ro.joint_vel[..., 1, 6]))
    assert np.all(np.isfinite(ro.joint_pos[..., rig.joint_mask]))
    target = ro.info["joint_target"]
    assert target.shape == (4, 60, 2, 7) and np.all(np.isnan(target[..., 1, 6]))
    assert_within_each_arms_limits(rig, cmd.time, ro.joint_pos, ro.joint_vel)
    # the record's TCP poses are the FK of its joints, and they follow the slow command
    pos, quat = rig.fk(ro.joint_pos)
    np.testing.assert_allclose(ro.ee_pos, pos, atol=1e-12)
    assert np.max(quat_angle(ro.ee_quat, quat)) < 1e-9
    assert np.max(np.linalg.norm(ro.ee_pos - cmd.pos, axis=-1)) < 0.02
    # the limit usage: each arm against its own limits, recorded with them
    u = ro.limit_usage
    assert u is not None and u.usage.shape == (4, 2, 4) and u.limits == rig.arm_limits
    worst = u.worst(0, rig.arm_names)
    for e in worst:
        lim = rig.arm_limits[rig.arm_names.index(e["arm"])]
        if e["kind"] != "position":
            assert e["limit"] == float(lim.array(e["kind"])[int(e["joint"]) - 1])


def test_an_arm_of_a_mixed_rig_moves_as_it_does_alone(rig: Rig) -> None:
    """IK and tracking are per arm: the UR5e's record equals a rig of the UR5e alone, bit for bit."""
    cmd = command(rig, np.random.default_rng(1), K=3, G=40, duration=2.0)
    both = KinematicBackend(rig, Scene()).execute(cmd)
    alone_rig = Rig((rig.arms[1],))
    alone = KinematicBackend(alone_rig, Scene()).execute(
        PoseCommand(cmd.time, cmd.pos[:, :, 1:], cmd.quat[:, :, 1:]))
    np.testing.assert_array_equal(both.joint_pos[:, :, 1, :6], alone.joint_pos[:, :, 0])
    np.testing.assert_array_equal(both.joint_vel[:, :, 1, :6], alone.joint_vel[:, :, 0])
    np.testing.assert_array_equal(both.ee_pos[:, :, 1], alone.ee_pos[:, :, 0])
    np.testing.assert_array_equal(both.limit_usage.usage[:, 1], alone.limit_usage.usage[:, 0])
    panda = Rig((rig.arms[0],))
    p_alone = KinematicBackend(panda, Scene()).execute(
        PoseCommand(cmd.time, cmd.pos[:, :, :1], cmd.quat[:, :, :1]))
    np.testing.assert_array_equal(both.joint_pos[:, :, 0], p_alone.joint_pos[:, :, 0])


def test_each_arm_saturates_at_its_own_acceleration_limit(rig: Rig) -> None:
    """Violent joint targets: the UR5e stops at 5 rad/s^2, the Panda goes beyond it."""
    rng = np.random.default_rng(2)
    be = KinematicBackend(rig, Scene(), tau=0.02)
    G, dt = 60, 0.05
    t = np.arange(G) * dt
    lo, hi = padded_limits(rig.arm_limits, "q_min"), padded_limits(rig.arm_limits, "q_max")
    target = rng.uniform(lo, hi, (8, G, 2, 7))  # anywhere in each arm's range
    target[:, :, 1, 6] = np.nan  # the UR5e's padding
    q, qd = be.track(t, np.moveaxis(target, 1, 2))  # (K, A, G, J)
    q, qd = np.moveaxis(q, 2, 1), np.moveaxis(qd, 2, 1)
    assert np.all(np.isnan(q[..., 1, 6])) and np.all(np.isnan(qd[..., 1, 6]))
    assert_within_each_arms_limits(rig, t, q, qd)
    acc = [np.max(np.abs(np.diff(rig.arm_joints(qd, a), axis=1))) / dt for a in range(2)]
    ur_max = rig.arm_limits[1].qdd_max.max()
    assert acc[1] == pytest.approx(ur_max, rel=1e-6)  # saturated at its own limit
    assert acc[0] > 1.5 * ur_max  # the Panda's limits are higher
    with pytest.raises(InvalidInputError, match=r"\(\.\.\., 2, 60, 7\)"):
        be.track(t, target)  # the arm axis must come before the time axis
    bad = np.moveaxis(target, 1, 2).copy()
    bad[0, 1, 3, 2] = np.nan  # inside the UR5e's own joints
    with pytest.raises(InvalidInputError, match="NaN"):
        be.track(t, bad)


def test_grasps_attach_to_any_arm(rig: Rig) -> None:
    p0, _ = rig.initial_tcp()
    scene = Scene((BoxObject("part", p0[1].copy(), np.array([1.0, 0, 0, 0]),
                             ((np.zeros(3), np.full(3, 0.02)),), mass=0.1),),
                  (Grasp(1, "part", 0.0, np.zeros(3), 0.01),))
    cmd = command(rig, np.random.default_rng(3), K=2, G=40, duration=2.0, amp=0.08)
    ro = KinematicBackend(rig, scene).execute(cmd)
    assert ro.info["grasped"].all()
    # carried: the part keeps its pose relative to the UR5e's TCP
    off = ro.object_pos[:, :, 0] - ro.ee_pos[:, :, 1]
    assert np.max(np.linalg.norm(off, axis=-1)) < 1e-9


def test_the_stepper_refuses_a_rig_with_other_arms() -> None:
    from dereps.sim.stepper import TaskStepper
    from dereps.tasks.spec import load_task

    task = load_task("assembly_ur5e")
    with pytest.raises(ConfigError, match=r"runs rigs of Pandas only; this rig has arm1 \(ur5e\)"):
        TaskStepper(task)


def test_the_builtin_mixed_assembly_runs_on_the_kinematic_backend() -> None:
    """assembly_ur5e: its demonstrations' ProMP conditioned on the task, executed."""
    from dereps.learn import LearnConfig
    from dereps.learn.build import build_skill

    skill, promp, demos, prior = build_skill(LearnConfig(task="assembly_ur5e", backend="kinematic",
                                                         seed=100))
    rig = skill.backend.rig
    assert rig.model_names == ("panda", "ur5e")
    ev, ro = skill.evaluate(prior.mean[None])
    assert not ro.failed[0] and ro.ik_error[0] < 1e-3
    assert_within_each_arms_limits(rig, skill.task.time, ro.joint_pos, ro.joint_vel)
    # the start: each arm at rest at its own start posture's TCP
    p0, _ = rig.initial_tcp()
    np.testing.assert_allclose(demos[0].poses[0, :, :3], p0, atol=0.05)
