"""MuJoCo backend: tracking, agreement with the kinematic backend, determinism, grasping,
failures, floating base."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from dereps.errors import ConfigError, InvalidInputError, UnknownNameError  # noqa: E402
from dereps.robots.rig import Rig  # noqa: E402
from dereps.rotations import quat_angle, quat_conjugate, rotate  # noqa: E402
from dereps.sim.backend import make_backend  # noqa: E402
from dereps.sim.mujoco import MujocoBackend, SceneOptions  # noqa: E402
from dereps.sim.rollout import PoseCommand, Rollout  # noqa: E402
from dereps.sim.scene import Scene  # noqa: E402

from ._helpers import board_scene, grasp_command, keyframe_command  # noqa: E402

pytestmark = pytest.mark.mujoco


def _slow_command(rig: Rig, K: int = 2, T: float = 4.0, G: int = 81, seed: int = 0) -> PoseCommand:
    """Contact-free TCP motions: smooth excursions of up to 14 cm from the home pose."""
    rng = np.random.default_rng(seed)
    p0, q0 = rig.initial_tcp()
    t = np.linspace(0.0, T, G)
    s = 0.5 - 0.5 * np.cos(2 * np.pi * t / T)  # out and back, at rest at both ends
    d = rng.uniform(-0.08, 0.08, size=(K, 1, rig.n_arms, 3))
    pos = p0[None, None] + d * s[None, :, None, None]
    quat = np.broadcast_to(q0, (K, G, rig.n_arms, 4)).copy()
    return PoseCommand(time=t, pos=pos, quat=quat)


def test_make_backend_builds_the_mujoco_backend(dual_rig):
    be = make_backend("mujoco", dual_rig, Scene(), nthread=1, timestep=0.002)
    assert isinstance(be, MujocoBackend) and be.name == "mujoco"
    assert be.rig is dual_rig and be.config.nthread == 1
    be.close()


def test_slow_motion_is_tracked_to_a_fraction_of_a_millimetre(dual_rig):
    be = MujocoBackend(dual_rig, Scene(), nthread=2)
    cmd = _slow_command(dual_rig)
    r = be.execute(cmd)
    assert isinstance(r, Rollout) and r.backend == "mujoco"
    assert r.ee_pos.shape == cmd.pos.shape and r.joint_pos.shape == cmd.pos.shape[:3] + (7,)
    np.testing.assert_array_equal(r.time, cmd.time)
    assert not r.failed.any(), r.failure
    err = np.linalg.norm(r.ee_pos - cmd.pos, axis=-1)
    assert err.max() < 2e-4  # measured 0.02 mm
    assert quat_angle(r.ee_quat, cmd.quat).max() < 1e-3
    # joint setpoints (IK) tracked in joint space too
    assert np.abs(r.joint_pos - r.info["joint_target"]).max() < 2e-3


@pytest.mark.parametrize("tau", [0.05, 0.005])
def test_agrees_with_the_kinematic_backend_on_a_slow_contact_free_motion(dual_rig, tau):
    """TCP gap below ``tau * v_max + 0.5 mm`` during the motion and 0.5 mm at rest.

    The kinematic backend follows its IK targets with a first-order lag ``tau``
    (lag ~ tau * TCP speed); the MuJoCo servos have velocity and torque
    feed-forward and track to ~0.02 mm.  With the default tau = 0.05 s and a
    7 cm/s motion the gap is 3.2 mm (0.3 mm at rest); with tau = 5 ms it is
    0.08 mm.
    """
    from dereps.sim.kinematic import KinematicBackend

    cmd = _slow_command(dual_rig, seed=1)
    rk = KinematicBackend(dual_rig, Scene(), tau=tau).execute(cmd)
    rm = MujocoBackend(dual_rig, Scene(), nthread=2).execute(cmd)
    v_max = np.linalg.norm(np.gradient(cmd.pos, cmd.time, axis=1), axis=-1).max()
    gap = np.linalg.norm(rk.ee_pos - rm.ee_pos, axis=-1)
    assert gap.max() < tau * v_max + 5e-4
    assert gap[:, -1].max() < 5e-4
    assert quat_angle(rk.ee_quat, rm.ee_quat).max() < 1e-2
    assert rk.object_pos.shape == rm.object_pos.shape == (2, cmd.n_steps, 0, 3)


def test_rollouts_are_deterministic_and_independent_of_threads_and_batching(dual_rig):
    scene = board_scene()
    cmd = grasp_command(dual_rig)
    cmd3 = PoseCommand(cmd.time, np.repeat(cmd.pos, 3, 0), np.repeat(cmd.quat, 3, 0))
    a = MujocoBackend(dual_rig, scene, nthread=2)
    r1 = a.execute(cmd3)
    r2 = a.execute(cmd3)
    b = MujocoBackend(dual_rig, scene, nthread=1, memory_budget_mb=1.0)  # 1 sample per chunk
    r3 = b.execute(cmd)
    for f in ("ee_pos", "ee_quat", "joint_pos", "joint_vel", "object_pos", "object_quat"):
        np.testing.assert_array_equal(getattr(r1, f), getattr(r2, f))
        for k in range(3):  # every copy of the same sample is bitwise identical
            np.testing.assert_array_equal(getattr(r1, f)[k], getattr(r3, f)[0])
    assert r3.info["chunk_size"] == 1


def _board_in_tcp(r: Rollout, arm: int) -> np.ndarray:
    """Board position in the TCP frame of ``arm``, (G, 3) m."""
    b = r.object_pos[0, :, 0]
    return np.array([rotate(quat_conjugate(r.ee_quat[0, g, arm]), b[g] - r.ee_pos[0, g, arm])
                     for g in range(b.shape[0])])


@pytest.mark.parametrize("mode", ["friction", "weld"])
def test_two_arms_lift_a_board(dual_rig, board_backend, mode):
    """The board (0.3 kg, on a pedestal) is grasped at 1.6 s and carried 23 cm up.

    Friction mode: the board is held only by the 60 N finger squeeze.  It must
    follow the grippers: final position within 3 mm of the planned carry,
    slip relative to each gripper below 3 mm, attitude within 5 mrad.
    (Measured at 2 ms steps: 1.6 mm, slip < 2 mm, 3.2 mrad; weld mode 1.2 mm,
    1.3 mm, 2.7 mrad -- the fingers squeeze in weld mode too.)
    """
    be = board_backend if mode == "friction" else MujocoBackend(
        dual_rig, board_scene(), nthread=2, grasp_mode="weld")
    r = be.execute(grasp_command(dual_rig))
    assert not r.failed.any(), r.failure
    t = r.time
    z = r.object_pos[0, :, 0, 2]
    assert z[t < 1.5].max() < 0.1205  # resting on its pedestal before the grasp
    assert z[-1] > 0.12 + 0.22  # lifted with the grippers
    np.testing.assert_allclose(r.object_pos[0, -1, 0], [0.55, 0.0, 0.35], atol=3e-3)
    for arm in (0, 1):
        rel = _board_in_tcp(r, arm)[t >= 2.0]
        assert np.ptp(rel, axis=0).max() < 3e-3
    assert quat_angle(r.object_quat[0, -1, 0], [1.0, 0, 0, 0]) < 5e-3
    fingers = r.info["finger_pos"][0, -1]
    assert np.all(np.abs(fingers - 0.025) < 2e-3)  # closed on the 5 cm wide board


def test_object_poses_are_body_frames_and_parts_rest_on_pedestals(dual_rig):
    """An asymmetric part (U-shaped groove, centre of mass off its body origin)
    is reported at its body frame, and it rests still on its pedestal."""
    from dereps.sim.scene import BoxObject

    groove = BoxObject(
        "groove", np.array([0.45, 0.22, 0.12]), np.array([0.9238795, 0.0, 0.0, 0.3826834]),
        ((np.array([0.0, 0.03, 0.0]), np.array([0.02, 0.02, 0.02])),
         (np.array([0.015, -0.01, 0.0]), np.array([0.005, 0.02, 0.02])),
         (np.array([-0.015, -0.01, 0.0]), np.array([0.005, 0.02, 0.02]))), 0.15)
    be = MujocoBackend(dual_rig, Scene((groove,)), nthread=1)
    r = be.execute(_slow_command(dual_rig, K=1, T=2.0, G=21))
    np.testing.assert_allclose(r.object_pos[0, 0, 0], groove.pos, atol=1e-12)
    assert quat_angle(r.object_quat[0, 0, 0], groove.quat) < 1e-7
    assert np.abs(r.object_pos[0, -1, 0] - groove.pos).max() < 2e-4
    assert quat_angle(r.object_quat[0, -1, 0], groove.quat) < 1e-3


def test_missed_grasp_leaves_the_board(dual_rig, board_backend):
    """Grippers that close 8 cm above the board (fingertips above it) do not lift it."""
    cmd = grasp_command(dual_rig)
    pos = cmd.pos.copy()
    pos[..., 2] += 0.08
    r = board_backend.execute(PoseCommand(cmd.time, pos, cmd.quat))
    assert r.object_pos[0, -1, 0, 2] < 0.121


def test_ik_failure_is_flagged_and_the_batch_goes_on(dual_rig):
    be = MujocoBackend(dual_rig, Scene(), nthread=2)
    cmd = _slow_command(dual_rig, K=2)
    pos = cmd.pos.copy()
    pos[1, 40:, 0] = [2.0, 0.3, 0.4]  # far out of reach
    r = be.execute(PoseCommand(cmd.time, pos, cmd.quat))
    assert list(r.failed) == [False, True]
    assert r.failure[0] == "" and "IK failed" in r.failure[1]
    assert r.ik_error[1] > 0.5 and r.ik_error[0] < 1e-3
    assert np.all(np.isfinite(r.ee_pos))


def test_unstable_physics_is_flagged_per_sample(dual_rig):
    """Sample 1 lowers the hand beside the board and sweeps it along the board,
    pushing it off its pedestal; with a tight travel bound (5 cm) the board's
    flight is reported as diverged physics, sample 0 (arms still) is fine."""
    be = MujocoBackend(dual_rig, board_scene(), nthread=2, max_object_travel=0.05)
    p0, q0 = dual_rig.initial_tcp()
    keys_t = [0.0, 1.0, 1.5, 2.5]
    calm = [p0, p0, p0, p0]
    sweep = [p0, [[0.5, 0.3, 0.2], p0[1]], [[0.5, 0.3, 0.12], p0[1]], [[0.5, -0.05, 0.12], p0[1]]]
    c0 = keyframe_command(dual_rig, keys_t, calm, None, 41)
    c1 = keyframe_command(dual_rig, keys_t, sweep, None, 41)
    cmd = PoseCommand(c0.time, np.concatenate([c0.pos, c1.pos]), np.concatenate([c0.quat, c1.quat]))
    r = be.execute(cmd)
    assert list(r.failed) == [False, True]
    assert r.failure[1].startswith("unstable physics") and "object" in r.failure[1]
    assert np.all(np.isfinite(r.object_pos))
    # the record of the failed sample is frozen at the last good step
    np.testing.assert_array_equal(r.object_pos[1, -1], r.object_pos[1, -2])


def test_stability_check_detects_nan_and_resets(board_backend):
    """The per-step checks flag non-finite states and MuJoCo's automatic resets."""
    be = board_backend
    L = be.layout
    n = 50
    sens = np.zeros((n, be.model.nsensordata))
    sens[:, L.sens_clock] = np.arange(n) * be.timestep
    sens[:, L.sens_object_pos[0]] = be.scene.objects[0].pos
    gidx = np.array([0, 25, 49])
    out = np.empty((3, be.model.nsensordata))
    assert be._check_stability(sens, gidx, out) == ""
    bad = sens.copy()
    bad[30:, 0] = np.nan
    msg = be._check_stability(bad, gidx, out)
    assert "non-finite" in msg and "t = 0.060" in msg and np.all(np.isfinite(out))
    reset = sens.copy()
    reset[40:, L.sens_clock] = 0.0
    assert "reset" in be._check_stability(reset, gidx, out)


def test_floating_base_moves_when_the_arms_move_and_a_fixed_base_does_not():
    G, T = 41, 3.0
    t = np.linspace(0.0, T, G)
    s = 0.5 - 0.5 * np.cos(np.pi * t / T)
    results = {}
    for floating in (True, False):
        rig = Rig.space(2, floating=floating)
        be = MujocoBackend(rig, Scene(), nthread=1, scene_options=SceneOptions(gravity=(0, 0, 0)))
        q = np.broadcast_to(rig.q_init, (1, G, 2, 7)).copy()
        q[0, :, :, 0] += 0.8 * s[:, None]  # both arms swing about their first joint
        q[0, :, 0, 1] += 0.4 * s
        r = be.execute_joint_targets(t, q)
        assert not r.failed.any(), r.failure
        results[floating] = r
    rf, rx = results[True], results[False]
    disp = np.linalg.norm(rf.base_pos[0, -1] - rf.base_pos[0, 0])
    rot = quat_angle(rf.base_quat[0, -1], rf.base_quat[0, 0])
    assert disp > 1e-3 and rot > 1e-3  # measured 2.5 mm, 15 mrad for a 300 kg base
    np.testing.assert_allclose(rx.base_pos[0], np.broadcast_to(rx.base_pos[0, 0], (G, 3)), atol=1e-12)
    assert quat_angle(rx.base_quat[0, -1], rx.base_quat[0, 0]) < 1e-9
    # the arms track their joint targets on either base
    assert np.abs(rf.joint_pos - rf.info["joint_target"]).max() < 2e-3


def test_bad_inputs_raise_clear_errors(dual_rig):
    be = MujocoBackend(dual_rig, Scene(), nthread=1)
    cmd = _slow_command(dual_rig, K=1, G=11)
    with pytest.raises(InvalidInputError, match="PoseCommand"):
        be.execute("not a command")
    with pytest.raises(InvalidInputError, match=r"shape \(K, 11, 2, 3\)"):
        be.execute(PoseCommand(cmd.time, cmd.pos[:, :, :1], cmd.quat[:, :, :1]))
    pos = cmd.pos.copy()
    pos[0, 3, 0, 0] = np.nan
    with pytest.raises(InvalidInputError, match="NaN or infinite"):
        be.execute(PoseCommand(cmd.time, pos, cmd.quat))
    with pytest.raises(InvalidInputError, match="start at 0"):
        be.execute(PoseCommand(cmd.time + 1.0, cmd.pos, cmd.quat))
    with pytest.raises(InvalidInputError, match="joint_pos must have shape"):
        be.execute_joint_targets(cmd.time, np.zeros((1, 11, 3, 7)))
    with pytest.raises(UnknownNameError, match="MuJoCo backend option"):
        MujocoBackend(dual_rig, Scene(), nthread=1, frobnicate=True)
    with pytest.raises(ConfigError, match="nthread"):
        MujocoBackend(dual_rig, Scene(), nthread=0)
    with pytest.raises(UnknownNameError, match="interpolation"):
        MujocoBackend(dual_rig, Scene(), nthread=1, interpolation="spline")
    with pytest.raises(UnknownNameError, match="grasp mode"):
        MujocoBackend(dual_rig, Scene(), nthread=1, grasp_mode="magnet")


def test_options_are_recorded(dual_rig):
    opts = SceneOptions(timestep=0.001)
    be = MujocoBackend(dual_rig, Scene(), nthread=1, scene_options=opts, timestep=0.004)
    assert be.timestep == pytest.approx(0.004)  # explicit keyword wins
    assert dataclasses.replace(opts, timestep=0.004) == be.options


def test_weld_mode_attaches_the_board_without_squeeze(dual_rig):
    """With 1 N fingers friction cannot hold the board, the planned weld does."""
    from dereps.sim.mujoco import ServoGains

    weak = SceneOptions(gains=ServoGains(grasp_force=1.0))
    cmd = grasp_command(dual_rig)
    z = {}
    for mode in ("friction", "weld"):
        be = MujocoBackend(dual_rig, board_scene(), nthread=2, grasp_mode=mode, scene_options=weak)
        r = be.execute(cmd)
        assert not r.failed.any(), r.failure
        z[mode] = r.object_pos[0, -1, 0, 2]
    assert z["friction"] < 0.2  # slipped out (or never lifted)
    assert z["weld"] > 0.34


def test_a_command_beyond_the_limits_is_rate_limited_and_recorded(dual_rig):
    """Sample 1 asks joint 1 for 2x its speed limit: MuJoCo executes it within the
    limit (franka::limitRate), its record says by how much the command exceeded it;
    sample 0 (within the limits) runs unchanged."""
    be = MujocoBackend(dual_rig, Scene(), nthread=2)
    t = np.linspace(0.0, 2.0, 51)
    q = np.broadcast_to(dual_rig.q_init, (2, t.size, 2, 7)).copy()
    ramp = np.clip((t - 0.5) / 1.0, 0.0, 1.0)
    s = ramp * ramp * (3 - 2 * ramp)  # smoothstep, peak speed 1.5 x amplitude / 1 s
    for k, amp in enumerate((0.5, 2.9)):  # 0.75 and 4.35 rad/s on joint 1 (limit 2.175)
        q[k, :, 0, 0] += amp * s
    r = be.execute_joint_targets(t, q)
    u = r.limit_usage.usage
    np.testing.assert_allclose(u[0, 0, 1], 0.75 / 2.175, rtol=0.02)
    assert u[1, 0, 1] > 1.9
    assert list(r.info["rate_limited"]) == [False, True]
    # executed speeds: sample 0 follows its command, sample 1 stays within the limit
    # (the servo tracks the limited setpoint stream; 5 % for its tracking error)
    assert np.abs(r.joint_vel[0, :, 0, 0]).max() == pytest.approx(0.75, rel=0.05)
    assert np.abs(r.joint_vel[1, :, 0, 0]).max() <= 1.05 * 2.175
    # the limited arm lags, then arrives (the stream ends at the command's last point)
    assert r.joint_pos[1, -1, 0, 0] == pytest.approx(q[1, -1, 0, 0], abs=0.05)
