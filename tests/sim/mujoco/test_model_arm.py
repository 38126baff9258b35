"""MuJoCo scenes of arms from their model files (:mod:`dereps.sim.mujoco.model_arm`, ``hand``).

The TCP site of every built-in arm in the compiled scene agrees with the
ArmModel's FK to 1e-9; the servos follow the model's torque limits; the
Franka Hand is the Panda's; the layout pads an arm with fewer joints; a
mixed rig (a Panda and a UR5e) holds its start posture and tracks a joint
motion on MuJoCo with NaN padding in the records; bad models get clear
errors.  Seeded, explicit tolerances.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

import mujoco  # noqa: E402

from dereps.errors import ConfigError  # noqa: E402
from dereps.robots import ArmMount, Rig  # noqa: E402
from dereps.robots.arm_model import ArmModel  # noqa: E402
from dereps.robots.arms import builtin_arm  # noqa: E402
from dereps.robots.joint_limits import JointLimits  # noqa: E402
from dereps.rotations import quat_to_matrix  # noqa: E402
from dereps.sim.mujoco.hand import HAND_TCP_Z, franka_hand_spec  # noqa: E402
from dereps.sim.mujoco.model_arm import SATURATION_ERROR, model_arm_spec  # noqa: E402
from dereps.sim.mujoco.scene import build_model  # noqa: E402
from dereps.sim.scene import Scene  # noqa: E402

from ...robosuite_models import needs_robosuite  # noqa: E402
from ._helpers import Q_START  # noqa: E402

FK_TOL = 1e-9  # m and rotation-matrix entries
UR_HOME = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
# a tool 15 cm beyond the flange, turned by pi (assembly_ur5e's UR5e)
UR_TCP = ([0.0, 0.0, 0.15], [0.0, 0.0, 0.0, 1.0])
TOOLS = {"ur5e": UR_TCP, "iiwa": ([0.0, 0.0, 0.1034], [1.0, 0.0, 0.0, 0.0]),
         "xarm7": ([0.01, -0.02, 0.13], [0.9238795325, 0.0, 0.0, 0.3826834324])}


def _site_pose(m: mujoco.MjModel, d: mujoco.MjData, name: str) -> tuple[np.ndarray, np.ndarray]:
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
    return d.site_xpos[i].copy(), d.site_xmat[i].reshape(3, 3).copy()


@pytest.fixture(scope="module")
def mixed_rig() -> Rig:
    try:
        ur5e = builtin_arm("ur5e", tcp_offset=UR_TCP)
    except Exception as exc:  # robosuite's model files not installed
        pytest.skip(str(exc))
    return Rig((ArmMount("arm0", [0.0, 0.35, 0.0], [1, 0, 0, 0], q_init=Q_START),
                ArmMount("arm1", [0.0, -0.35, 0.0], [0.9659258263, 0, 0, 0.2588190451],
                         q_init=UR_HOME, model=ur5e)))


def test_the_hand_frame_puts_the_tcp_on_its_axis() -> None:
    m = franka_hand_spec().compile()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    p, R = _site_pose(m, d, "tcp")
    np.testing.assert_allclose(p, [0.0, 0.0, HAND_TCP_Z], atol=1e-12)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
    acts = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(2)]
    assert acts == ["finger_left", "finger_right"]
    assert {m.geom(i).name for i in range(m.ngeom)} >= {"left_finger_pad", "right_finger_pad"}


@needs_robosuite
@pytest.mark.parametrize("name", sorted(TOOLS))
def test_the_scene_tcp_is_the_arm_models_fk(name: str) -> None:
    arm = builtin_arm(name, tcp_offset=TOOLS[name])
    rng = np.random.default_rng(11)
    q_init = 0.5 * (arm.limits.q_min + arm.limits.q_max)
    mount_q = np.array([0.9238795325, 0.0, 0.3826834324, 0.0])
    rig = Rig((ArmMount("arm0", [0.1, -0.2, 0.3], mount_q, q_init=q_init, model=arm),))
    m, layout = build_model(rig, Scene(), visual=False)
    d = mujoco.MjData(m)
    n = arm.n_joints
    lo, hi = np.maximum(arm.limits.q_min, -3.0), np.minimum(arm.limits.q_max, 3.0)
    for _ in range(10):
        q = rng.uniform(lo, hi)
        d.qpos[layout.arm_qpos[0, :n]] = q
        mujoco.mj_kinematics(m, d)
        p, R = _site_pose(m, d, "arm0/tcp")
        p_ref, q_ref = rig.arm_fk(0, q)
        np.testing.assert_allclose(p, p_ref, atol=FK_TOL)
        np.testing.assert_allclose(R, quat_to_matrix(q_ref), atol=FK_TOL)


@needs_robosuite
def test_the_servos_follow_the_models_torque_limits() -> None:
    arm = builtin_arm("ur5e", tcp_offset=UR_TCP)
    spec = model_arm_spec(arm)
    m = spec.compile()
    tau = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])  # robosuite's UR5e motors (UR's data)
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"joint{j + 1}") for j in range(6)]
    np.testing.assert_allclose(m.actuator_forcerange[ids, 1], tau)
    np.testing.assert_allclose(-m.actuator_biasprm[ids, 1], tau / SATURATION_ERROR)  # pid: -kp
    np.testing.assert_allclose(-m.actuator_biasprm[ids, 2], 0.1 * tau / SATURATION_ERROR)  # -kv
    setpoint = m.actuator_ctrladr[ids]  # the position setpoint: the first of a pid's 3 controls
    np.testing.assert_allclose(m.actuator_ctrlrange[setpoint, 0], arm.limits.q_min)
    np.testing.assert_allclose(m.actuator_ctrlrange[setpoint, 1], arm.limits.q_max)
    # no damping or friction of the model's own; gravity compensation on every arm body
    jnt = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"joint{j + 1}") for j in range(6)]
    assert np.all(m.dof_damping[m.jnt_dofadr[jnt]] == 0.0)
    assert np.all(m.dof_frictionloss[m.jnt_dofadr[jnt]] == 0.0)
    assert np.all(m.body_gravcomp[1:] == 1.0)
    # the hand sits on a spacer: the TCP is 15 cm beyond the flange, the hand's 10.34 cm
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "tool_spacer") >= 0


def test_the_layout_pads_an_arm_with_fewer_joints(mixed_rig: Rig) -> None:
    _, L = build_model(mixed_rig, Scene(), visual=False)
    assert L.n_joints == (7, 6) and L.max_joints == 7
    assert L.arm_qpos.shape == (2, 7) and L.arm_qpos[1, 6] == -1 and L.sens_joint_pos[1, 6] == -1
    np.testing.assert_array_equal(L.joint_mask, [[True] * 7, [True] * 6 + [False]])
    assert np.all(L.arm_qpos[L.joint_mask] >= 0)
    assert len(set(L.arm_qpos[L.joint_mask].tolist())) == 13
    np.testing.assert_allclose(L.joint_offset[0], [0, 0, 0, 0, 0, np.pi / 2, np.pi / 4])
    np.testing.assert_array_equal(L.joint_offset[1], 0.0)


def test_a_mixed_rig_tracks_a_joint_motion_on_mujoco(mixed_rig: Rig) -> None:
    from dereps.sim.mujoco import MujocoBackend

    be = MujocoBackend(mixed_rig, Scene(), nthread=1)
    try:
        G = 41
        t = np.linspace(0.0, 2.0, G)
        q0 = mixed_rig.q_init  # (2, 7), NaN padding
        s = 0.5 * (1 - np.cos(np.pi * t / t[-1]))[:, None, None]  # smooth 0 -> 1
        dq = np.zeros((2, 7))
        dq[0, :7] = [0.2, 0.1, -0.1, 0.15, 0.1, -0.1, 0.2]
        dq[1, :6] = [0.2, -0.1, 0.1, 0.15, -0.1, 0.2]
        q = (q0 + s * dq)[None]  # (1, G, 2, 7)
        ro = be.execute_joint_targets(t, q)
        assert not ro.failed.any()
        assert np.all(np.isnan(ro.joint_pos[..., 1, 6])) and np.all(np.isnan(ro.joint_vel[..., 1, 6]))
        mask = mixed_rig.joint_mask
        err = np.abs(ro.joint_pos[0][:, mask] - q[0][:, mask])
        assert err.max() < 5e-3  # rad: the servos track (feed-forward of the inverse dynamics)
        p_fk, _ = mixed_rig.fk(ro.joint_pos[0])
        np.testing.assert_allclose(ro.ee_pos[0], p_fk, atol=1e-6)  # the TCP site is the FK's TCP
        assert np.all(np.isnan(ro.info["joint_target"][..., 1, 6]))
    finally:
        be.close()


def test_an_arm_without_a_model_file_or_too_short_a_tool_is_refused() -> None:
    panda = builtin_arm("panda")  # built from DH parameters: no file
    assert panda.source is None
    with pytest.raises(ConfigError, match="has no model file"):
        model_arm_spec(panda)
    bare = ArmModel(name="bare", joint_names=("j1",), base_body="world", ee_frame="",
                    joint_pos=np.zeros((1, 3)), joint_quat=[[1, 0, 0, 0]], joint_axis=[[0, 0, 1]],
                    joint_ref=np.zeros(1), ee_pos=np.zeros(3), ee_quat=[1, 0, 0, 0],
                    limits=JointLimits(name="bare", q_min=[-1.0], q_max=[1.0], qd_max=[1.0],
                                       qdd_max=[1.0], qddd_max=[1.0]))
    with pytest.raises(ConfigError, match="has no model file"):
        model_arm_spec(bare)


@needs_robosuite
def test_a_tcp_closer_than_the_hands_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"lies 0\.0500 m beyond its flange.*0\.1034"):
        model_arm_spec(builtin_arm("iiwa", tcp_offset=([0.0, 0.0, 0.05], [1.0, 0.0, 0.0, 0.0])))


def test_a_model_in_degrees_is_refused(tmp_path) -> None:
    xml = tmp_path / "arm.xml"
    xml.write_text("""<mujoco><worldbody><body name="base"><body name="l1" pos="0 0 0.1">
      <joint name="j1" axis="0 0 1" range="-90 90"/><geom type="capsule" size="0.03" fromto="0 0 0 0 0 0.3"/>
      <body name="ee" pos="0 0 0.3"/></body></body></worldbody>
      <actuator><motor joint="j1" ctrlrange="-10 10" ctrllimited="true"/></actuator></mujoco>""")
    arm = ArmModel.from_mjcf(xml, ee_body="ee", qd_max=1.0, qdd_max=1.0, qddd_max=10.0)
    with pytest.raises(ConfigError, match="degrees"):
        model_arm_spec(arm)


@needs_robosuite
def test_a_space_rig_with_an_arm_from_its_model_floats_and_predicts_its_reaction() -> None:
    """A free-floating rig of two Pandas and an xArm 7: the base's predicted reaction to the arms'
    motion (:func:`~dereps.sim.mujoco.reaction.predict_base_motion`, used to lead the IK) agrees
    with MuJoCo's, so the padding-free 7-joint xArm and the Pandas are indexed alike."""
    import dataclasses

    from dereps.sim.mujoco import MujocoBackend
    from dereps.sim.mujoco.reaction import predict_base_motion

    xarm = builtin_arm("xarm7", tcp_offset=([0.0, 0.0, 0.1034], [1.0, 0.0, 0.0, 0.0]))
    rig = Rig.space(3)
    q_x = np.array([0.0, -0.3, 0.0, 0.8, 0.0, 1.1, 0.0])
    arms = (*rig.arms[:2], dataclasses.replace(rig.arms[2], q_init=q_x, model=xarm))
    rig = dataclasses.replace(rig, arms=arms)
    be = MujocoBackend(rig, Scene(), nthread=1)
    try:
        G = 21
        t = np.linspace(0.0, 1.0, G)
        s = 0.5 * (1 - np.cos(np.pi * t / t[-1]))[:, None, None]
        q = (rig.q_init + 0.3 * s * np.ones((3, 7)))[None]
        ro = be.execute_joint_targets(t, q)
        assert not ro.failed.any()
        moved = np.linalg.norm(ro.base_pos[0, -1] - ro.base_pos[0, 0])
        assert moved > 1e-4  # the arms' motion pushes the floating body
        pos, _ = predict_base_motion(be.model, be.layout, be.initial_state(q[:, 0]), t,
                                     q - be.layout.joint_offset)
        assert np.linalg.norm(pos[0, -1] - ro.base_pos[0, -1]) < 0.2 * moved
    finally:
        be.close()


def _three_joint_arm(tmp_path, *, last_body: str = 'name="l3" ', flange: str = "flange",
                     actuators: str | None = None) -> ArmModel:
    """A 3-joint arm file (the shapes of a real one: base, links, a flange body, motors)."""
    acts = actuators if actuators is not None else (
        '<motor joint="j1" ctrlrange="-50 50"/>'
        '<general joint="j2" forcerange="-40 40" biastype="affine" gainprm="100" biasprm="0 -100 0"/>'
        '<motor joint="j3" ctrlrange="-20 20" gear="2"/>')
    xml = tmp_path / "arm3.xml"
    xml.write_text(f"""<mujoco model="arm3"><compiler angle="radian"/><worldbody>
      <body name="base"><geom type="cylinder" size="0.05 0.05"/>
        <body name="l1" pos="0 0 0.1"><joint name="j1" axis="0 0 1" range="-3 3"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.04"/>
          <body name="l2" pos="0 0 0.3"><joint name="j2" axis="0 1 0" range="-2 2"/>
            <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.04"/>
            <body {last_body}pos="0.3 0 0"><joint name="j3" axis="0 1 0" range="-2 2"/>
              <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.03"/>
              <body name="{flange}" pos="0.2 0 0" quat="0.7071068 0 0.7071068 0"/>
            </body></body></body></body></worldbody>
      <actuator>{acts}</actuator></mujoco>""")
    return ArmModel.from_mjcf(xml, ee_body=flange, base_body="base", qd_max=2.0, qdd_max=5.0,
                              qddd_max=2500.0, tcp_offset=([0.0, 0.0, 0.12], [1.0, 0.0, 0.0, 0.0]))


@pytest.mark.parametrize("case", ["named", "unnamed last body", "flange named hand"])
def test_a_users_arm_file_is_built_where_its_fk_says(tmp_path, case: str) -> None:
    """Unnamed bodies and element names the hand uses (``hand``) do not move the TCP."""
    arm = _three_joint_arm(tmp_path, last_body="" if case == "unnamed last body" else 'name="l3" ',
                           flange="hand" if case == "flange named hand" else "flange")
    rig = Rig((ArmMount("arm0", [0.0, 0.35, 0.0], [1, 0, 0, 0], q_init=Q_START),
               ArmMount("arm1", [0.1, -0.3, 0.05], [0.9238795325, 0.0, 0.0, 0.3826834324],
                        q_init=[0.1, 0.2, 0.3], model=arm)))
    m, layout = build_model(rig, Scene(), visual=False)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, 3)
        d.qpos[layout.arm_qpos[1, :3]] = q
        mujoco.mj_kinematics(m, d)
        p, R = _site_pose(m, d, "arm1/tcp")
        p_ref, q_ref = rig.arm_fk(1, q)
        np.testing.assert_allclose(p, p_ref, atol=FK_TOL)
        np.testing.assert_allclose(R, quat_to_matrix(q_ref), atol=FK_TOL)


def test_torque_limits_are_read_as_mujoco_resolves_them(tmp_path) -> None:
    """MJCF's default ``ctrllimited="auto"``: a motor's ctrlrange times gain and gear; a forcerange."""
    from dereps.sim.mujoco.model_arm import model_torque_limits

    np.testing.assert_allclose(model_torque_limits(_three_joint_arm(tmp_path)), [50.0, 40.0, 40.0])
    with pytest.raises(ConfigError, match=r"no torque limit for j3"):
        model_torque_limits(_three_joint_arm(tmp_path, actuators=(
            '<motor joint="j1" ctrlrange="-50 50"/><motor joint="j2" ctrlrange="-5 5"/>')))
