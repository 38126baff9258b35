"""Tests of dereps.robots.rig: mounts, world-frame FK/IK and the two layouts."""

from __future__ import annotations

import numpy as np
import pytest

from dereps.errors import ConfigError, InvalidInputError
from dereps.robots import ArmMount, FloatingBase, Rig, panda
from dereps.robots.joint_limits import FR3
from dereps.robots.panda import Q_HOME, Q_MAX, Q_MIN
from dereps.rotations import (
    quat_angle,
    quat_exp,
    quat_multiply,
    quat_to_matrix,
    rotate,
)


def random_rig(rng: np.random.Generator, n_arms: int = 3) -> Rig:
    arms = tuple(
        ArmMount(f"a{i}", rng.uniform(-0.5, 0.5, 3), quat_exp(rng.uniform(-2, 2, 3)))
        for i in range(n_arms)
    )
    return Rig(arms, base_pos=rng.uniform(-1, 1, 3), base_quat=quat_exp(rng.uniform(-2, 2, 3)))


def test_world_fk_is_per_arm_fk_through_base_and_mount() -> None:
    rng = np.random.default_rng(0)
    rig = random_rig(rng)
    q = rng.uniform(Q_MIN, Q_MAX, (5, 4, 3, 7))
    pos, quat = rig.fk(q)
    assert pos.shape == (5, 4, 3, 3) and quat.shape == (5, 4, 3, 4)
    R_b = quat_to_matrix(rig.base_quat)
    for a, mount in enumerate(rig.arms):
        p_loc, q_loc = panda.fk(q[..., a, :])
        expected_p = (
            rig.base_pos + R_b @ mount.pos + rotate(quat_multiply(rig.base_quat, mount.quat), p_loc)
        )
        expected_q = quat_multiply(rig.base_quat, quat_multiply(mount.quat, q_loc))
        np.testing.assert_allclose(pos[..., a, :], expected_p, atol=1e-12)
        assert np.max(quat_angle(quat[..., a, :], expected_q)) < 1e-9
    bp, bq = rig.arm_base_world()
    np.testing.assert_allclose(bp, [rig.base_pos + R_b @ m.pos for m in rig.arms], atol=1e-12)
    assert bq.shape == (3, 4)


def test_world_ik_round_trip() -> None:
    rng = np.random.default_rng(1)
    rig = random_rig(rng, 2)
    K, G = 4, 20
    t = np.linspace(0, 1, G)
    q = np.clip(
        Q_HOME + 0.2 * np.sin(2 * np.pi * t[:, None, None] + rng.uniform(0, 6, (K, 1, 2, 7))),
        Q_MIN,
        Q_MAX,
    )
    pos, quat = rig.fk(q)
    res = rig.ik_trajectory(pos, quat, q_init=q[:, 0])
    assert res.q.shape == (K, G, 2, 7)
    assert res.pos_error.shape == res.rot_error.shape == (K, G, 2)
    assert res.ok.shape == (K,) and res.ok.all()
    p2, q2 = rig.fk(res.q)
    assert np.max(np.linalg.norm(p2 - pos, axis=-1)) < 1e-4
    assert np.max(quat_angle(q2, quat)) < 1e-3
    # default q_init (the mounts' postures) also works for these near-home targets
    assert rig.ik_trajectory(pos, quat).ok.all()


def test_ik_ok_requires_every_arm() -> None:
    rig = Rig.dual_panda()
    p0, q0 = rig.initial_tcp()
    pos = np.broadcast_to(p0, (2, 3, 2, 3)).copy()
    quat = np.broadcast_to(q0, (2, 3, 2, 4)).copy()
    pos[1, 2, 1] = [3.0, 0.0, 0.0]  # arm 1 of sample 1 out of reach at the last step
    res = rig.ik_trajectory(pos, quat)
    assert res.ok.tolist() == [True, False]
    assert res.pos_error[1, 2, 1] > 1.0 and res.pos_error[1, 2, 0] < 1e-6


def test_dual_panda_layout() -> None:
    rig = Rig.dual_panda()
    assert rig.n_arms == 2 and rig.floating is None
    assert rig.arm_names == ("arm0", "arm1")
    bp, bq = rig.arm_base_world()
    np.testing.assert_allclose(bp, [[0, 0.35, 0], [0, -0.35, 0]], atol=1e-15)
    np.testing.assert_allclose(bq, [[1, 0, 0, 0], [1, 0, 0, 0]], atol=1e-15)
    p, q = rig.initial_tcp()
    np.testing.assert_allclose(p, [[0.30689, 0.35, 0.48688], [0.30689, -0.35, 0.48688]], atol=1e-5)
    np.testing.assert_allclose(
        quat_to_matrix(q), np.broadcast_to(np.diag([1.0, -1, -1]), (2, 3, 3)), atol=1e-12
    )
    wide = Rig.dual_panda(separation=1.0, base_pos=(0, 0, 0.1))
    np.testing.assert_allclose(wide.arm_base_world()[0], [[0, 0.5, 0.1], [0, -0.5, 0.1]])
    np.testing.assert_allclose(rig.q_init, np.tile(Q_HOME, (2, 1)))


@pytest.mark.parametrize("n", [2, 3, 4, 6])
def test_space_layout(n: int) -> None:
    rig = Rig.space(n)
    assert rig.n_arms == n
    fb = rig.floating
    assert isinstance(fb, FloatingBase) and fb.mass == 300.0
    hx, hy, hz = fb.half_size
    # uniform box inertia
    np.testing.assert_allclose(
        fb.inertia, 100.0 * np.array([hy**2 + hz**2, hx**2 + hz**2, hx**2 + hy**2])
    )
    bp, bq = rig.arm_base_world()
    # bases on the front face, on a ring of radius 0.5, z axes out of the face (+x)
    np.testing.assert_allclose(bp[:, 0], hx)
    np.testing.assert_allclose(np.linalg.norm(bp[:, 1:], axis=1), 0.5, atol=1e-12)
    np.testing.assert_allclose(bp[0], [hx, 0.5, 0.0], atol=1e-12)
    R = quat_to_matrix(bq)
    np.testing.assert_allclose(R[:, :, 2], np.tile([1.0, 0, 0], (n, 1)), atol=1e-12)
    # each arm's x axis points at the face centre
    np.testing.assert_allclose(R[:, 1:, 0], -bp[:, 1:] / 0.5, atol=1e-12)
    # home TCPs: 0.487 m in front of the face, 0.5 - 0.307 m from the axis, pointing at the face
    p, q = rig.initial_tcp()
    np.testing.assert_allclose(p[:, 0], hx + 0.48688, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(p[:, 1:], axis=1), 0.5 - 0.30689, atol=1e-5)
    np.testing.assert_allclose(
        quat_to_matrix(q)[:, :, 2], np.tile([-1.0, 0, 0], (n, 1)), atol=1e-12
    )
    # all arms reach a shared point above the face centre
    target = np.array([hx + 0.4, 0.0, 0.0])
    pos = np.broadcast_to(target, (1, 1, n, 3))
    quat = np.broadcast_to(q, (1, 1, n, 4))
    assert rig.ik_trajectory(pos, quat, iters_first=100).ok.all()


def test_space_options() -> None:
    rig = Rig.space(3, floating=False, radius=0.4, mass=100.0)
    assert rig.floating is None
    np.testing.assert_allclose(np.linalg.norm(rig.arm_base_world()[0][:, 1:], axis=1), 0.4)
    rig = Rig.space(2, inertia=(1.0, 2.0, 3.0), half_size=(0.5, 0.6, 0.7), base_pos=(1, 2, 3))
    np.testing.assert_allclose(rig.floating.inertia, [1, 2, 3])
    np.testing.assert_allclose(rig.arm_base_world()[0][0], [1.5, 2.5, 3.0], atol=1e-12)


@pytest.mark.parametrize("n", [1, 7, 2.5, True])
def test_space_rejects_bad_arm_counts(n) -> None:
    with pytest.raises(ConfigError):
        Rig.space(n)


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="unique"):
        Rig((ArmMount("a", np.zeros(3), [1, 0, 0, 0]), ArmMount("a", np.ones(3), [1, 0, 0, 0])))
    with pytest.raises(ConfigError):
        Rig(())
    with pytest.raises(ConfigError, match="quaternion"):
        ArmMount("a", np.zeros(3), np.zeros(4))
    with pytest.raises(ConfigError, match="shape"):
        ArmMount("a", np.zeros(2), [1, 0, 0, 0])
    with pytest.raises(ConfigError, match="panda joint limits"):  # joint 4 must be < 0
        Rig((ArmMount("a", np.zeros(3), [1, 0, 0, 0], q_init=np.zeros(7)),))
    with pytest.raises(ConfigError, match="fr3 joint limits"):  # joint 6 must be > 0.5445
        Rig.dual_panda(q_init=[0, 0, 0, -2.0, 0, 0.2, 0.0], limits=FR3)
    with pytest.raises(ConfigError, match="JointLimits"):
        Rig((ArmMount("a", np.zeros(3), [1, 0, 0, 0]),), limits="fr3")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        FloatingBase(mass=-1.0, inertia=np.ones(3), half_size=np.ones(3))
    with pytest.raises(ConfigError):
        FloatingBase(mass=1.0, inertia=np.array([1, 0, 1.0]), half_size=np.ones(3))
    with pytest.raises(ConfigError):
        Rig.dual_panda(separation=0.0)
    with pytest.raises(ConfigError):
        Rig.dual_panda(q_init=np.zeros(5))


def test_mount_arrays_are_frozen_and_normalised() -> None:
    m = ArmMount("a", [0, 0, 0], [2.0, 0, 0, 0])
    np.testing.assert_allclose(m.quat, [1, 0, 0, 0])
    with pytest.raises(ValueError):
        m.pos[0] = 1.0
    rig = Rig.dual_panda()
    p, _ = rig.arm_base_world()
    p[0, 0] = 99.0  # a copy: the rig is unchanged
    assert rig.arm_base_world()[0][0, 0] == 0.0


def test_kinematics_reject_bad_shapes() -> None:
    rig = Rig.dual_panda()
    with pytest.raises(InvalidInputError, match="A = 2"):
        rig.fk(np.zeros((3, 7)))
    with pytest.raises(InvalidInputError):
        rig.fk(np.full((2, 7), np.nan))
    with pytest.raises(InvalidInputError):
        rig.ik_trajectory(np.zeros((2, 3)), np.ones((2, 4)))  # no time axis
    with pytest.raises(InvalidInputError, match="A = 2"):
        rig.ik_trajectory(np.zeros((1, 4, 3, 3)), np.ones((1, 4, 3, 4)))
    with pytest.raises(InvalidInputError):
        rig.ik_trajectory(np.zeros((1, 4, 2, 3)), np.ones((1, 5, 2, 4)))
