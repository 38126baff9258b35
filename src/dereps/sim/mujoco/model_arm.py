"""Any serial arm as a MuJoCo asset: the arm's own MJCF/URDF, with the Panda's actuation and hand.

:func:`model_arm_spec` turns the model file an
:class:`~dereps.robots.arm_model.ArmModel` was read from (its ``source``:
one of robosuite's arms of :mod:`dereps.robots.arms`, or the user's file)
into the single-arm spec :func:`dereps.sim.mujoco.scene.build_spec`
attaches once per arm, with the element names and the actuation of the
Panda's (:func:`~dereps.sim.mujoco.franka.franka_arm_spec`), so that the
backend drives every arm of a mixed rig the same way:

* **Joints** ``joint1`` ... ``jointn``: the chain's joints, base to tip,
  renamed; their angles are the model's ``qpos`` (the ArmModel's angles);
  range the ArmModel's limits; no damping and no friction loss (the servo
  damps), the Panda's rotor inertia (``ServoGains.armature``).
* **Gravity compensation** on every body of the arm (as on the Panda).
* **Servos**: one MuJoCo ``pid`` actuator per joint with inputs
  ``[q_ref, qd_ref, tau_ff]``, as the Panda's.  The torque limit is the
  model's own (the ``ctrlrange`` of a motor on the joint, or the joint's
  ``actuatorfrcrange``; robosuite's are the makers' published torques).  The
  gains scale with it: ``kp = tau_max / SATURATION_ERROR`` (the servo
  saturates at that position error, as the Panda's large joints do at
  87 N m / 4500 N m/rad) and ``kv = kp / 10`` (the Panda's ratio).  The
  model's own actuators, sensors and keyframes are removed.
* **The Franka Hand** (:func:`~dereps.sim.mujoco.hand.franka_hand_spec`) on
  the flange, placed so that its TCP is the ArmModel's TCP (the end
  effector with its ``tcp_offset``); where that TCP lies farther from the
  flange than the hand's 0.1034 m, a cylindrical spacer (an adapter plate)
  fills the gap.  The site ``tcp``, the fingers and their servos are the
  Panda's, so a grasp means the same on every arm.

The MuJoCo forward kinematics of the TCP site equal the ArmModel's FK
(``tests/test_model_arm.py`` checks it to 1e-9 for every built-in arm).
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from dereps.errors import ConfigError
from dereps.robots.arm_model import ArmModel
from dereps.rotations import matrix_to_quat, quat_to_matrix
from dereps.sim.mujoco.franka import ServoGains, add_joint_servo, servo_joint
from dereps.sim.mujoco.hand import HAND_BODY, HAND_TCP_Z, franka_hand_spec, strip_prefix

__all__ = ["SATURATION_ERROR", "model_arm_spec", "model_torque_limits", "model_arm_base"]

#: Position error at which a joint servo of a model arm saturates, rad:
#: ``kp = tau_max / SATURATION_ERROR`` (the Panda's joints 1-2: 87 / 4500 = 0.019 rad).
SATURATION_ERROR = 0.02
_KV_PER_KP = 0.1  # the Panda's kv / kp
_SPACER_RADIUS = 0.03  # m, the adapter plate between a flange and the hand
_HAND_PREFIX = "tool/"  # attach prefix, stripped from the element names again


def _load_spec(model: ArmModel) -> mujoco.MjSpec:
    if model.source is None:
        raise ConfigError(
            f"arm {model.name!r} has no model file (ArmModel.source): the MuJoCo scene builds "
            "an arm from the MJCF/URDF it was read from (ArmModel.from_mjcf with a path, "
            "dereps.robots.arms.builtin_arm)")
    try:
        spec = mujoco.MjSpec.from_file(model.source)
    except ValueError as exc:
        raise ConfigError(f"cannot load the model of arm {model.name!r}: {exc}") from exc
    if spec.compiler.degree:
        # attached into the scene (radians), a model in degrees would be read wrongly
        raise ConfigError(
            f"the model of arm {model.name!r} gives angles in degrees (MJCF's default); "
            "the scene attaches models in radians: add <compiler angle=\"radian\"/> and "
            "write its angles in radians")
    # every body gets a name: the scene finds bodies by name (an unnamed one would match
    # the wrong body or none); the ArmModel names the chain's joints, so they are named
    for i, body in enumerate(spec.bodies):
        if not body.name:
            body.name = f"_body{i}"
    if model.base_body == "":
        raise ConfigError(
            f"the base body of arm {model.name!r} has no name in its model file: name it "
            "(the MuJoCo scene mounts the arm by its base body)")
    return spec


def _compiled_pose(spec: mujoco.MjSpec, q: NDArray, joints: tuple[str, ...]
                   ) -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = spec.compile()
    d = mujoco.MjData(m)
    for name, v in zip(joints, q, strict=True):
        d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]] = v
    mujoco.mj_kinematics(m, d)
    return m, d


def _body_pose(m: mujoco.MjModel, d: mujoco.MjData, name: str) -> tuple[NDArray, NDArray]:
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
    return d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy()


def _flange(m: mujoco.MjModel, d: mujoco.MjData, model: ArmModel, p_last: NDArray,
            R_last: NDArray, default: NDArray) -> NDArray[np.float64]:
    """Origin of the end-effector frame (the flange) in the last chain body's frame, m."""
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, model.ee_frame) if model.ee_frame else -1
    if site >= 0:
        return R_last.T @ (d.site_xpos[site] - p_last)
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, model.ee_frame) if model.ee_frame else -1
    if body >= 0:
        return R_last.T @ (d.xpos[body] - p_last)
    return default


def model_torque_limits(model: ArmModel, spec: mujoco.MjSpec | None = None) -> NDArray[np.float64]:
    """The torque limit of each joint of the arm's model file, N m, shape (n,).

    From an actuator on the joint: its ``forcerange`` times its gear, or for
    a motor its ``ctrlrange`` times gain and gear; else the joint's
    ``actuatorfrcrange``.  Limits MJCF leaves on ``auto`` count (MuJoCo's
    compiler resolves them).

    Raises
    ------
    ConfigError
        A joint without a torque limit in the model (the message names it).
    """
    spec = _load_spec(model) if spec is None else spec
    m = spec.compile()  # MuJoCo resolves ctrllimited/forcelimited="auto" here
    tau = np.full(model.n_joints, np.nan)
    index = {j: i for i, j in enumerate(model.joint_names)}
    for a in range(m.actuator_trntype.shape[0]):
        if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        i = index.get(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, int(m.actuator_trnid[a, 0])))
        if i is None:
            continue
        gear = abs(float(m.actuator_gear[a, 0]))
        if m.actuator_forcelimited[a]:
            tau[i] = gear * float(np.max(np.abs(m.actuator_forcerange[a])))
        elif (m.actuator_ctrllimited[a] and m.actuator_biastype[a] == 0
              and m.actuator_gaintype[a] == 0 and m.actuator_ctrlnum[a] == 1):
            c = int(m.actuator_ctrladr[a])  # a motor: force = gain * ctrl
            tau[i] = gear * abs(float(m.actuator_gainprm[a, 0])) * float(np.max(np.abs(m.actuator_ctrlrange[c])))
    for name, i in index.items():
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if np.isnan(tau[i]) and j >= 0 and m.jnt_actfrclimited[j]:
            tau[i] = float(np.max(np.abs(m.jnt_actfrcrange[j])))
    missing = [n for n, i in index.items() if not (np.isfinite(tau[i]) and tau[i] > 0)]
    if missing:
        raise ConfigError(
            f"the model of arm {model.name!r} gives no torque limit for {', '.join(missing)}: "
            "the MuJoCo servos need one per joint (a motor with ctrlrange on the joint, or "
            "the joint's actuatorfrcrange, in N m)")
    return tau


def model_arm_base(model: ArmModel) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pose of the model file's world in the arm's base frame: ``(pos (3,) m, quat (4,))``.

    The scene attaches the file at ``mount * this`` so that the ArmModel's
    base body lands on the rig's mount (identity when the base body is the
    file's world origin, as in robosuite's models).
    """
    spec = _load_spec(model)
    m, d = _compiled_pose(spec, np.array(model.joint_ref), model.joint_names)
    if model.base_body in ("", "world"):
        return np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    p, R = _body_pose(m, d, model.base_body)
    return -R.T @ p, matrix_to_quat(R.T)


#: Element names of the Franka Hand and the spacer that model_arm_spec adds to an arm.
_HAND_NAMES = frozenset({"hand", "hand_link7", "left_finger", "right_finger", "finger_left",
                         "finger_right", "tcp", "left_finger_pad", "right_finger_pad",
                         "tool_spacer"})


def _free_hand_names(spec: mujoco.MjSpec, last: str) -> str:
    """Rename the file's elements whose names the hand uses (``hand`` -> ``hand_arm``); ``last``'s new name."""
    for group in (spec.bodies, spec.sites, spec.geoms):
        for el in group:
            if el.name in _HAND_NAMES:
                if el.name == last:
                    last = el.name + "_arm"
                el.name = el.name + "_arm"
    return last


def model_arm_spec(
    model: ArmModel,
    gains: ServoGains | None = None,
    pad_solref: tuple[float, float] = (0.01, 1.0),
    pad_solimp: tuple[float, ...] = (0.95, 0.99, 0.001, 0.5, 2.0),
) -> mujoco.MjSpec:
    """Single-arm spec of ``model``'s file with servos, the Franka Hand and the TCP site.

    Parameters
    ----------
    model : ArmModel
        With ``source`` (the file it was read from).
    gains : ServoGains, optional
        Its ``armature`` and the finger values are used; the arm's gains
        follow from its torque limits (module docstring).
    pad_solref, pad_solimp : tuple of float
        Finger-pad contact parameters.

    Returns
    -------
    mujoco.MjSpec
        Joints ``joint1`` ... ``jointn``, ``finger_left``, ``finger_right``;
        actuators of the same names (pid: inputs ``[q_ref, qd_ref, tau_ff]``);
        site ``tcp``; body ``hand``.

    Raises
    ------
    ConfigError
        No model file, a file in degrees, joints outside the chain, a joint
        without a torque limit.
    """
    gains = gains or ServoGains()
    spec = _load_spec(model)
    tau = model_torque_limits(model, spec)
    chain = model.joint_names
    other = [j.name for j in spec.joints if j.name not in chain]
    if other:
        raise ConfigError(
            f"the model of arm {model.name!r} has joints outside its chain ({', '.join(other)}): "
            "the MuJoCo scene mounts the Franka Hand on the flange; give a file of the arm alone")
    # where the flange's body holds the TCP, before anything is renamed
    m, d = _compiled_pose(spec, np.array(model.joint_ref), chain)
    last = m.body(m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, chain[-1])]).name
    p_last, R_last = _body_pose(m, d, last)
    p_base, R_base = ((np.zeros(3), np.eye(3)) if model.base_body in ("", "world")
                      else _body_pose(m, d, model.base_body))
    p_tcp_b, q_tcp_b = model.fk(np.array(model.joint_ref))  # TCP in the base frame
    p_tcp = p_base + R_base @ p_tcp_b
    R_tcp = R_base @ quat_to_matrix(q_tcp_b)
    R_rel = R_last.T @ R_tcp
    p_rel = R_last.T @ (p_tcp - p_last)  # TCP in the last body's frame
    p_hand = p_rel - R_rel @ np.array([0.0, 0.0, HAND_TCP_Z])  # the hand frame H
    p_flange = _flange(m, d, model, p_last, R_last, p_hand)
    reach = float(R_rel[:, 2] @ (p_rel - p_flange))
    if reach < HAND_TCP_Z - 1e-6:
        raise ConfigError(
            f"the TCP of arm {model.name!r} lies {reach:.4f} m beyond its flange along the tool "
            f"axis; the Franka Hand it is given puts its TCP {HAND_TCP_Z} m beyond its mount: "
            "give the arm a tcp_offset at least that far along the flange's z axis")

    last = _free_hand_names(spec, last)
    for act in list(spec.actuators):
        spec.delete(act)
    for el in list(spec.sensors) + list(spec.keys):
        spec.delete(el)
    for body in spec.bodies:
        if body.name != "world":
            body.gravcomp = 1.0
    lo, hi = model.limits.q_min, model.limits.q_max
    for i, name in enumerate(chain):  # via temporary names: a file's "joint2" may be joint 1
        spec.joint(name).name = f"_chain{i}"
    for i in range(len(chain)):
        servo_joint(spec.joint(f"_chain{i}"), f"joint{i + 1}", lo[i], hi[i], gains.armature)
    qd_max = model.limits.qd_max
    for i in range(len(chain)):
        kp = tau[i] / SATURATION_ERROR
        add_joint_servo(spec, f"joint{i + 1}", kp, _KV_PER_KP * kp, lo[i], hi[i], qd_max[i], tau[i])

    last_body = spec.body(last)
    gap = p_hand - p_flange
    if np.linalg.norm(gap) > 1e-3:  # an adapter plate from the flange to the hand
        last_body.add_geom(name="tool_spacer", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                           fromto=np.concatenate([p_flange, p_hand]),
                           size=[_SPACER_RADIUS, 0.0, 0.0], rgba=[0.25, 0.25, 0.27, 1.0],
                           mass=0.0, contype=1, conaffinity=1, group=1)
    hand = franka_hand_spec(gains, pad_solref, pad_solimp)
    frame = last_body.add_frame(pos=p_hand, quat=matrix_to_quat(R_rel))
    frame.attach_body(hand.body(HAND_BODY), _HAND_PREFIX, "")
    strip_prefix(spec, _HAND_PREFIX)
    return spec

