"""Where each quantity of a compiled scene lives: :class:`SceneLayout` and :func:`index_model`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from dereps.errors import BackendError
from dereps.sim.mujoco.franka import ASSET_JOINT_OFFSET, N_ARM_JOINTS
from dereps.sim.mujoco.hand import hand_body_name
from dereps.sim.mujoco.options import SceneOptions
from dereps.sim.scene import Scene

__all__ = ["SceneLayout", "index_model"]

@dataclass(frozen=True)
class SceneLayout:
    """Where the quantities of a compiled scene live in ``qpos``/``ctrl``/``sensordata``.

    All index arrays are integer ndarrays.  ``A`` arms, ``O`` objects,
    ``J`` the largest joint count of an arm (7 for Pandas).  An arm with
    fewer joints (``n_joints[a] < J``) has the padding value -1 in the last
    ``J - n_joints[a]`` columns of every ``(A, J)`` index array: use
    :attr:`joint_mask` to select its joints (a -1 would address the last
    element of an array).

    Attributes
    ----------
    n_arms : int
    object_names : tuple of str, length O
    arm_qpos : ndarray, shape (A, J)
        ``qpos`` addresses of the arm joints (asset angles).
    arm_dof : ndarray, shape (A, J)
        ``qvel`` addresses of the arm joints.
    finger_qpos : ndarray, shape (A, 2)
        ``qpos`` addresses of the finger slide joints (m, 0 closed, 0.04 open).
    finger_dof : ndarray, shape (A, 2)
    arm_ctrl_pos, arm_ctrl_vel, arm_ctrl_ff : ndarray, shape (A, J)
        ``ctrl`` indices of the position setpoint (asset angle, rad), velocity
        setpoint (rad/s) and feed-forward torque (N m) of the joint servos.
    finger_ctrl : ndarray, shape (A, 2)
        ``ctrl`` indices of the finger position targets.
    object_qpos : ndarray, shape (O,)
        First ``qpos`` address of each object's free joint (pos 3, quat 4).
    object_dof : ndarray, shape (O,)
    object_body : ndarray, shape (O,)
    base_qpos : int
        First ``qpos`` address of the base's free joint, -1 for a fixed base.
    base_dof : int
    base_body : int
    tcp_site : ndarray, shape (A,)
    hand_body : ndarray, shape (A,)
        The body of each arm that carries the hand and the TCP site
        (:func:`~dereps.sim.mujoco.hand.hand_body_name`).
    sens_tcp_pos, sens_tcp_quat : ndarray, shape (A, 3) / (A, 4)
        ``sensordata`` indices of the TCP site pose.
    sens_joint_pos, sens_joint_vel : ndarray, shape (A, J)
        ``sensordata`` indices of the arm joint angles (asset) and velocities.
    sens_finger_pos : ndarray, shape (A, 2)
    sens_object_pos, sens_object_quat : ndarray, shape (O, 3) / (O, 4)
    sens_base_pos, sens_base_quat : ndarray, shape (3,) / (4,)
    sens_clock : int
        ``sensordata`` index of the simulation clock (detects auto-resets).
    weld_eq : dict
        ``(arm, object name) -> equality id`` of the grasp welds (weld mode only).
    floating : bool
    n_joints : tuple of int, length A
        Joints of each arm (default: 7 each, Pandas).
    joint_offset : ndarray, shape (A, J)
        The rig's joint angles minus the model's ``qpos``, rad:
        ``qpos = q - joint_offset`` (a Panda's
        :data:`~dereps.sim.mujoco.franka.ASSET_JOINT_OFFSET`, 0 for an arm
        from its model file and in the padding; default: a Panda's for every arm).
    """

    n_arms: int
    object_names: tuple[str, ...]
    arm_qpos: NDArray[np.int64]
    arm_dof: NDArray[np.int64]
    finger_qpos: NDArray[np.int64]
    finger_dof: NDArray[np.int64]
    arm_ctrl_pos: NDArray[np.int64]
    arm_ctrl_vel: NDArray[np.int64]
    arm_ctrl_ff: NDArray[np.int64]
    finger_ctrl: NDArray[np.int64]
    object_qpos: NDArray[np.int64]
    object_dof: NDArray[np.int64]
    object_body: NDArray[np.int64]
    base_qpos: int
    base_dof: int
    base_body: int
    tcp_site: NDArray[np.int64]
    hand_body: NDArray[np.int64]
    sens_tcp_pos: NDArray[np.int64]
    sens_tcp_quat: NDArray[np.int64]
    sens_joint_pos: NDArray[np.int64]
    sens_joint_vel: NDArray[np.int64]
    sens_finger_pos: NDArray[np.int64]
    sens_object_pos: NDArray[np.int64]
    sens_object_quat: NDArray[np.int64]
    sens_base_pos: NDArray[np.int64]
    sens_base_quat: NDArray[np.int64]
    sens_clock: int
    weld_eq: dict = field(default_factory=dict)
    floating: bool = False
    n_joints: tuple[int, ...] = ()
    joint_offset: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 7)))

    def __post_init__(self) -> None:
        pandas = not self.n_joints  # the defaults describe a rig of Pandas
        if pandas:
            object.__setattr__(self, "n_joints", (int(self.arm_qpos.shape[1]),) * self.n_arms)
        if self.joint_offset.shape != self.arm_qpos.shape:
            if not (pandas and self.arm_qpos.shape[1:] == (N_ARM_JOINTS,)):
                raise BackendError(f"SceneLayout: joint_offset must have shape {self.arm_qpos.shape} "
                                   "(the rig's angles minus qpos), or leave n_joints and "
                                   "joint_offset at their defaults for a rig of Pandas")
            object.__setattr__(self, "joint_offset", np.tile(ASSET_JOINT_OFFSET, (self.n_arms, 1)))

    @property
    def max_joints(self) -> int:
        """``J``: the largest joint count of an arm."""
        return int(self.arm_qpos.shape[1])

    @property
    def joint_mask(self) -> NDArray[np.bool_]:
        """Which columns of an ``(A, J)`` joint array are joints, shape (A, J) (False: padding)."""
        return np.arange(self.max_joints)[None, :] < np.array(self.n_joints)[:, None]

    @property
    def unpadded(self) -> bool:
        """True when every arm has ``J`` joints (no padding)."""
        return all(n == self.max_joints for n in self.n_joints)


# --------------------------------------------------------------------------- the arm



def _ids(model: mujoco.MjModel, objtype: Any, names: list[str]) -> NDArray[np.int64]:
    out = []
    for n in names:
        i = mujoco.mj_name2id(model, objtype, n)
        if i < 0:
            raise BackendError(f"internal: {objtype.name} {n!r} missing from the compiled model")
        out.append(i)
    return np.asarray(out, dtype=np.int64)


def _sensor_idx(model: mujoco.MjModel, name: str) -> NDArray[np.int64]:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if i < 0:
        raise BackendError(f"internal: sensor {name!r} missing from the compiled model")
    adr = int(model.sensor_adr[i])
    return np.arange(adr, adr + int(model.sensor_dim[i]), dtype=np.int64)



def index_model(
    model: mujoco.MjModel, rig: Any, scene: Scene, options: SceneOptions | None = None
) -> SceneLayout:
    """:class:`SceneLayout` of a model compiled from :func:`build_spec`.

    Raises
    ------
    BackendError
        If an expected element is missing (the model was not built here).
    """
    options = options or SceneOptions()
    A = len(rig.arms)
    models = [getattr(a, "model", None) for a in rig.arms]
    counts = tuple(N_ARM_JOINTS if m is None else int(m.n_joints) for m in models)
    Jmax = max(counts)
    J = mujoco.mjtObj.mjOBJ_JOINT

    def padded(rows: list[NDArray[np.int64]]) -> NDArray[np.int64]:
        out = np.full((A, Jmax), -1, dtype=np.int64)
        for i, r in enumerate(rows):
            out[i, :len(r)] = r
        return out

    jnt = [_ids(model, J, [f"arm{i}/joint{j + 1}" for j in range(counts[i])]) for i in range(A)]
    fjnt = np.array([_ids(model, J, [f"arm{i}/finger_left", f"arm{i}/finger_right"])
                     for i in range(A)])
    act = [_ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR, [f"arm{i}/joint{j + 1}" for j in range(counts[i])])
           for i in range(A)]
    fact = np.array([_ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR,
                          [f"arm{i}/finger_left", f"arm{i}/finger_right"]) for i in range(A)])
    ctrladr = model.actuator_ctrladr
    act_all = np.concatenate(act)
    if np.any(model.actuator_ctrlnum[act_all] != 3) or np.any(model.actuator_ctrlnum[fact] != 1):
        raise BackendError("internal: unexpected actuator control sizes")
    offset = np.zeros((A, Jmax))
    for i, m in enumerate(models):
        if m is None:
            offset[i, :N_ARM_JOINTS] = ASSET_JOINT_OFFSET
    offset.setflags(write=False)
    names = list(scene.object_names)
    obj_jnt = _ids(model, J, [f"{n}/free" for n in names]) if names else np.zeros(0, np.int64)
    obj_body = _ids(model, mujoco.mjtObj.mjOBJ_BODY, names) if names else np.zeros(0, np.int64)
    floating = rig.floating is not None
    base_body = int(_ids(model, mujoco.mjtObj.mjOBJ_BODY, ["base"])[0])
    if floating:
        bj = int(_ids(model, J, ["base/free"])[0])
        base_qpos, base_dof = int(model.jnt_qposadr[bj]), int(model.jnt_dofadr[bj])
    else:
        base_qpos = base_dof = -1
    weld = {}
    if options.grasp_mode == "weld":
        for g in scene.grasps:
            weld[(int(g.arm), g.obj)] = int(
                _ids(model, mujoco.mjtObj.mjOBJ_EQUALITY, [f"weld/arm{int(g.arm)}/{g.obj}"])[0]
            )

    def stack(fmt: str, per: int = 1) -> NDArray[np.int64]:
        return np.array([_sensor_idx(model, fmt.format(i=i)) for i in range(per)])

    layout = SceneLayout(
        n_arms=A,
        object_names=tuple(names),
        arm_qpos=padded([model.jnt_qposadr[r] for r in jnt]),
        arm_dof=padded([model.jnt_dofadr[r] for r in jnt]),
        finger_qpos=model.jnt_qposadr[fjnt].astype(np.int64),
        finger_dof=model.jnt_dofadr[fjnt].astype(np.int64),
        arm_ctrl_pos=padded([ctrladr[r] for r in act]),
        arm_ctrl_vel=padded([ctrladr[r] + 1 for r in act]),
        arm_ctrl_ff=padded([ctrladr[r] + 2 for r in act]),
        finger_ctrl=ctrladr[fact].astype(np.int64),
        object_qpos=model.jnt_qposadr[obj_jnt].astype(np.int64),
        object_dof=model.jnt_dofadr[obj_jnt].astype(np.int64),
        object_body=obj_body,
        base_qpos=base_qpos,
        base_dof=base_dof,
        base_body=base_body,
        tcp_site=_ids(model, mujoco.mjtObj.mjOBJ_SITE, [f"arm{i}/tcp" for i in range(A)]),
        hand_body=_ids(model, mujoco.mjtObj.mjOBJ_BODY,
                       [f"arm{i}/{hand_body_name(models[i])}" for i in range(A)]),
        sens_tcp_pos=stack("arm{i}/tcp_pos", A),
        sens_tcp_quat=stack("arm{i}/tcp_quat", A),
        sens_joint_pos=padded([np.concatenate([_sensor_idx(model, f"arm{i}/q{j + 1}")
                                               for j in range(counts[i])]) for i in range(A)]),
        sens_joint_vel=padded([np.concatenate([_sensor_idx(model, f"arm{i}/qd{j + 1}")
                                               for j in range(counts[i])]) for i in range(A)]),
        sens_finger_pos=np.array([np.concatenate([_sensor_idx(model, f"arm{i}/{f}")
                                                  for f in ("finger_left", "finger_right")])
                                  for i in range(A)]),
        sens_object_pos=(np.array([_sensor_idx(model, f"{n}/pos") for n in names])
                         if names else np.zeros((0, 3), np.int64)),
        sens_object_quat=(np.array([_sensor_idx(model, f"{n}/quat") for n in names])
                          if names else np.zeros((0, 4), np.int64)),
        sens_base_pos=_sensor_idx(model, "base/pos"),
        sens_base_quat=_sensor_idx(model, "base/quat"),
        sens_clock=int(_sensor_idx(model, "clock")[0]),
        weld_eq=weld,
        floating=floating,
        n_joints=counts,
        joint_offset=offset,
    )
    return layout
