"""The floating base's reaction: zero-momentum prediction against MuJoCo, the lead's geometry,
and grippers that reach world-frame targets on a floating base when the IK leads it."""

from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from dereps.errors import ConfigError, InvalidInputError, TaskFileError  # noqa: E402
from dereps.robots.rig import Rig  # noqa: E402
from dereps.rotations import quat_angle, quat_conjugate, quat_multiply, quat_normalize, rotate  # noqa: E402
from dereps.sim.mujoco import MujocoBackend, SceneOptions  # noqa: E402
from dereps.sim.mujoco.reaction import lead_base_motion, predict_base_motion  # noqa: E402
from dereps.sim.mujoco.scene import official_to_asset  # noqa: E402
from dereps.sim.rollout import PoseCommand  # noqa: E402
from dereps.sim.scene import Scene  # noqa: E402
from dereps.tasks.spec import parse_task  # noqa: E402

pytestmark = pytest.mark.mujoco

G, T = 41, 2.0


def _swing(rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """A contact-free joint motion of every arm (rad), smooth at both ends: (G,), (1, G, A, 7)."""
    t = np.linspace(0.0, T, G)
    s = 0.5 - 0.5 * np.cos(np.pi * t / T)
    q = np.broadcast_to(rig.q_init, (1, G, rig.n_arms, 7)).copy()
    q[0, :, :, 0] += 0.6 * s[:, None]
    q[0, :, 0, 1] += 0.3 * s
    q[0, :, 1, 3] -= 0.3 * s
    return t, q


def _backend(rig: Rig, **kw) -> MujocoBackend:
    return MujocoBackend(rig, Scene(), nthread=1, scene_options=SceneOptions(gravity=(0, 0, 0)), **kw)


def test_zero_momentum_prediction_follows_the_simulated_base():
    rig = Rig.space(3, floating=True)
    be = _backend(rig)
    t, q = _swing(rig)
    ro = be.execute_joint_targets(t, q)
    assert not ro.failed.any(), ro.failure
    # predicted from the joints the servos realised (the model's input is a joint path)
    bpos, bquat = predict_base_motion(be.model, be.layout, be.initial_state(ro.joint_pos[:, 0]), t,
                                      official_to_asset(ro.joint_pos), substeps=8)
    turn = quat_angle(ro.base_quat[0], ro.base_quat[0, :1])  # (G,) rad
    miss = quat_angle(bquat[0], ro.base_quat[0])
    assert turn.max() > 5e-3  # the arms turn the body by several mrad
    assert miss.max() < 0.01 * turn.max() + 1e-5, (miss.max(), turn.max())  # 0.08 % measured
    shift = np.linalg.norm(ro.base_pos[0] - ro.base_pos[0, :1], axis=-1)
    np.testing.assert_allclose(bpos[0], ro.base_pos[0], atol=0.01 * shift.max() + 1e-6)


def test_prediction_needs_a_floating_base_and_agreeing_shapes():
    be = _backend(Rig.space(2, floating=False))
    t, q = _swing(be.rig)
    with pytest.raises(InvalidInputError, match="free-floating"):
        predict_base_motion(be.model, be.layout, be.initial_state(q[:, 0]), t, official_to_asset(q))
    be = _backend(Rig.space(2, floating=True))
    s0 = be.initial_state(q[:, 0])
    with pytest.raises(InvalidInputError, match="q_asset"):
        predict_base_motion(be.model, be.layout, s0, t, official_to_asset(q[:, :-1]))
    bad = official_to_asset(q)
    bad[0, 3, 0, 0] = np.nan
    with pytest.raises(InvalidInputError, match="finite"):
        predict_base_motion(be.model, be.layout, s0, t, bad)
    with pytest.raises(InvalidInputError, match="increasing"):
        predict_base_motion(be.model, be.layout, s0, t[::-1], official_to_asset(q))


def test_led_targets_land_on_the_world_targets_for_the_displaced_base():
    rng = np.random.default_rng(3)
    K, Gs, A = 2, 5, 3
    pos = rng.normal(size=(K, Gs, A, 3))
    quat = quat_normalize(rng.normal(size=(K, Gs, A, 4)))
    bpos, bquat = rng.normal(size=(K, Gs, 3)), quat_normalize(rng.normal(size=(K, Gs, 4)))
    p0, q0 = rng.normal(size=3), quat_normalize(rng.normal(size=4))
    lpos, lquat = lead_base_motion(pos, quat, bpos, bquat, p0, q0)
    # a TCP pose (x, Q) planned for the base at (p0, R0) lands at p + R R0^T (x - p0), R R0^T Q
    move = quat_multiply(bquat, quat_conjugate(q0))[:, :, None, :]
    np.testing.assert_allclose(bpos[:, :, None, :] + rotate(move, lpos - p0), pos, atol=1e-12)
    assert quat_angle(quat_multiply(move, lquat), quat).max() < 1e-9
    # no displacement: the targets are unchanged
    same = lead_base_motion(pos, quat, np.broadcast_to(p0, bpos.shape),
                            np.broadcast_to(q0, bquat.shape), p0, q0)
    np.testing.assert_allclose(same[0], pos, atol=1e-12)


def test_leading_the_reaction_puts_the_grippers_on_their_world_targets():
    rig = Rig.space(3, floating=True)
    t, q = _swing(rig)
    pos, quat = rig.fk(q)  # (1, G, A, 3), (1, G, A, 4): the swing's TCP path, base at rest
    cmd = PoseCommand(time=t, pos=pos, quat=quat)
    err = {}
    for lead in (0, 2):
        ro = _backend(rig, reaction_lead=lead).execute(cmd)
        assert not ro.failed.any(), ro.failure
        err[lead] = np.linalg.norm(ro.ee_pos[0, -1] - pos[0, -1], axis=-1).max()
    assert err[0] > 3e-3  # the body's turn moves the grippers by millimetres
    assert err[2] < 0.1 * err[0], err  # 10.8 -> 0.7 mm measured


def test_reaction_lead_is_validated():
    with pytest.raises(ConfigError, match="reaction_lead"):
        _backend(Rig.space(2, floating=True), reaction_lead=-1)
    with pytest.raises(ConfigError, match="reaction_lead"):
        _backend(Rig.space(2, floating=True), reaction_lead=1.5)


def test_task_file_reaction_lead_needs_a_floating_base():
    import tomllib
    from importlib import resources

    data = tomllib.loads(resources.files("dereps.tasks").joinpath("space_assembly3.toml").read_text())
    data["rig"]["reaction_lead"] = 2
    assert parse_task(data).rig.reaction_lead == 2
    data["rig"]["floating"] = False
    with pytest.raises(TaskFileError, match="reaction_lead"):
        parse_task(data)
