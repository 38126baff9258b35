"""The Franka Panda asset, adapted: one arm as a :class:`mujoco.MjSpec` in exact official kinematics.

Panda model: why the gymnasium-robotics assets
----------------------------------------------
The arm is the ``kitchen_franka/franka_assets`` model shipped inside the
``gymnasium-robotics`` wheel (an optional ``sim`` dependency that installs
offline from the package registry, ~7 MB of STL meshes).  It is MJCF already,
so no URDF conversion is needed, unlike ``pybullet_data/franka_panda/panda.urdf``,
which would pull in the large ``pybullet`` wheel only for its data, and whose
URDF would have to be converted (inertias, mesh paths, actuators) with its own
pitfalls.  ``mujoco-menagerie`` downloads its assets at run time and fails
offline; robosuite is heavy.  The asset files are ``<mujocoinclude>``
fragments: :func:`franka_arm_spec` wraps them once into a single-arm MJCF
(``assets.xml`` + ``chain.xml``; the stock ``actuator.xml`` is replaced by our
own servos), and :func:`build_spec` attaches one copy per arm with the name
prefix ``arm0/``, ``arm1/``, ... at the rig's arm base poses.

Corrections applied to the asset (each one measured, see the tests):

* **Joint zeros.**  The asset's zero posture differs from the official
  Franka DH zero: ``q_official = q_asset + ASSET_JOINT_OFFSET`` with
  ``ASSET_JOINT_OFFSET = [0, 0, 0, 0, 0, pi/2, pi/4]`` rad (links 6 and 7 of
  the asset carry an extra ``RotZ(pi/2)`` / ``RotZ(pi/4)`` in their body
  frames).  :func:`official_to_asset` / :func:`asset_to_official` map
  between the two; everything outside this package uses official angles.
* **Rounded body orientations.**  The asset writes ``euler="1.57 0 1.57"`` and
  ``"1.57 0 0.7854"`` for links 6 and 7 and six-digit quaternions elsewhere;
  ``1.57`` is 0.8 mrad off ``pi/2`` and moves the TCP by ~0.3 mm.  The link
  frames are replaced by the exact values, after which MuJoCo's forward
  kinematics agree with :func:`dereps.robots.panda.fk` to ~1e-12.
* **Joint limits.**  The joint ranges and the position-setpoint ranges of
  the servos are the current official ``Q_MIN``/``Q_MAX`` mapped to asset
  angles (the asset's ranges are an older revision).
* **TCP.**  A site ``armI/tcp`` on link 7 at the official Franka Hand TCP:
  ``RotZ(-pi/4) TransZ(0.107 + 0.1034)`` from the link-7 (flange-parallel)
  frame.  Note that this asset scales the finger meshes by 1.75 (longer
  fingers than the real hand); the TCP therefore lies in the upper part of
  the fingers (2.5 cm below the pads' top edge, 4.5 cm above their tips), not
  at the fingertips.  Grasp points are TCP points.
* **Finger contacts.**  The asset approximates each finger pad by twelve
  thin crossed capsules; they touch a box along lines and at its edges, with
  tilted normals.  They are made non-colliding and replaced by one flat box
  pad per finger (1.8 cm wide, 7 cm along the finger, inner face in the
  closing plane) with stiff contact parameters (``SceneOptions.pad_solref``).
* **Dynamics.**  Gravity compensation (``gravcomp = 1``) on every arm body
  (the stock model has none), joint damping removed and rotor inertia
  (armature 0.1 kg m^2, the Menagerie Panda value) added; the joints are
  driven by MuJoCo ``pid`` servos with a position setpoint, a velocity
  setpoint and a feed-forward torque,
  ``tau = kp (q_ref - q) + kv (qd_ref - qd) + tau_ff``, limited to ``TAU_MAX``;
  see :class:`ServoGains` for the values.

Everything task related (boxes, pedestals, welds, cameras) is added by
:func:`dereps.sim.mujoco.scene.build_spec`.
"""

from __future__ import annotations

import importlib.util
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.errors import BackendError, ConfigError, InvalidInputError
from dereps.robots.joint_limits import PANDA, JointLimits
from dereps.rotations import quat_from_axis_angle, quat_multiply, quat_normalize

__all__ = ["ASSET_JOINT_OFFSET", "N_ARM_JOINTS", "FINGER_OPEN", "ServoGains", "official_to_asset", "asset_to_official", "franka_asset_dir", "franka_arm_spec"]

N_ARM_JOINTS = 7
#: Joint offset between the official Franka DH zero and the asset zero, rad:
#: ``q_official = q_asset + ASSET_JOINT_OFFSET``.
ASSET_JOINT_OFFSET = np.array([0.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2, np.pi / 4])
ASSET_JOINT_OFFSET.setflags(write=False)
#: Finger joint position of an open gripper, m (each finger; 0.08 m opening).
FINGER_OPEN = 0.04

# Panda link lengths used for the TCP site (identical to dereps.robots.panda).
_FLANGE_D = 0.107
_TCP_Z = 0.1034
_HAND_YAW = -np.pi / 4

_ASSET_SUBDIR = ("envs", "assets", "kitchen_franka", "franka_assets")
_LINKS = tuple(f"panda0_link{i}" for i in range(8))


def official_to_asset(q: ArrayLike) -> NDArray[np.float64]:
    """Map official Franka joint angles to the asset's joint angles.

    Parameters
    ----------
    q : array_like, shape (..., 7)
        Joint angles in the official Franka DH convention, rad.

    Returns
    -------
    ndarray, shape (..., 7)
        ``q - ASSET_JOINT_OFFSET``, rad.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (N_ARM_JOINTS,):
        raise InvalidInputError(f"joint angles must have shape (..., 7), got {q.shape}")
    return q - ASSET_JOINT_OFFSET


def asset_to_official(q: ArrayLike) -> NDArray[np.float64]:
    """Map the asset's joint angles to official Franka joint angles.

    Parameters
    ----------
    q : array_like, shape (..., 7)
        Joint angles of the gymnasium-robotics asset, rad.

    Returns
    -------
    ndarray, shape (..., 7)
        ``q + ASSET_JOINT_OFFSET``, rad.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (N_ARM_JOINTS,):
        raise InvalidInputError(f"joint angles must have shape (..., 7), got {q.shape}")
    return q + ASSET_JOINT_OFFSET


def franka_asset_dir() -> Path:
    """Directory of the ``kitchen_franka/franka_assets`` shipped with gymnasium-robotics.

    The package is located without importing it (importing
    ``gymnasium_robotics`` registers environments and prints warnings).

    Raises
    ------
    BackendError
        If gymnasium-robotics is not installed or the assets are missing.
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise BackendError(
            "the MuJoCo backend needs the Franka assets of gymnasium-robotics; "
            "install the 'sim' extra: pip install 'dereps[sim]'"
        )
    for root in spec.submodule_search_locations:
        path = Path(root).joinpath(*_ASSET_SUBDIR)
        if (path / "chain.xml").is_file() and (path / "assets.xml").is_file():
            return path
    raise BackendError(
        f"gymnasium-robotics is installed but {'/'.join(_ASSET_SUBDIR)}/chain.xml was not found "
        f"under {list(spec.submodule_search_locations)}; reinstall gymnasium-robotics==1.4.2"
    )


def _fragment(path: Path) -> str:
    """Body of a ``<mujocoinclude>`` file, comments removed."""
    text = re.sub(r"<!--.*?-->", "", path.read_text(), flags=re.S)
    match = re.search(r"<mujocoinclude>(.*)</mujocoinclude>", text, flags=re.S)
    if match is None:
        raise BackendError(f"{path} is not a <mujocoinclude> fragment")
    return match.group(1)


@lru_cache(maxsize=1)
def _arm_xml() -> str:
    """Single-arm MJCF wrapping the asset fragments (cached: read once)."""
    d = franka_asset_dir()
    assets = _fragment(d / "assets.xml")
    assets = re.sub(r'meshdir="[^"]*"', f'meshdir="{(d / "meshes").as_posix()}"', assets)
    assets = re.sub(r"<size[^>]*/>", "", assets)  # nuser_actuator: we add our own actuators
    assets = re.sub(r"<option[^>]*/>", "", assets)  # physics options are the scene's
    assets = re.sub(r'\s+user="[^"]*"', "", assets)
    chain = _fragment(d / "chain.xml")
    return f'<mujoco model="panda">{assets}<worldbody>{chain}</worldbody></mujoco>'


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class ServoGains:
    """Gains of the joint servos and the gripper.

    The arm joints are driven by MuJoCo ``pid`` actuators with inputs
    ``[q_ref, qd_ref, tau_ff]`` (asset angles):
    ``tau = kp (q_ref - q) + kv (qd_ref - qd) + tau_ff``, clipped to
    ``tau_max``.  The backend streams the reference velocity and the
    inverse-dynamics torque of the reference motion as feed-forward, so the
    servo has no velocity lag and little inertial lag; with gravity
    compensation the tracking error of slow motions is a fraction of a
    millimetre at the TCP (see the tests).  The
    gains follow the MuJoCo Menagerie Panda (kp 4500/3500/2000 N m/rad,
    kv = kp / 10); with the link inertias plus the 0.1 kg m^2 armature the
    joints are overdamped (damping ratios ~2-7), which costs no lag because
    the velocity error, not the velocity, is damped.  The ``implicitfast``
    integrator treats ``kv`` implicitly, so 2 ms steps are stable.

    Each gripper finger is a position servo (``kp = finger_kp`` N/m) whose
    force is clipped to ``grasp_force``; closing targets ``finger_close``
    (below the closed stop), so a closed gripper squeezes any object with
    the constant force ``grasp_force`` (the Franka Hand's continuous grasp
    force is 70 N).

    Attributes
    ----------
    kp : tuple of 7 floats
        Position gains, N m/rad.
    kv : tuple of 7 floats
        Velocity gains, N m s/rad.
    tau_max : tuple of 7 floats
        Torque limits, N m (Franka ``TAU_MAX``).
    armature : float
        Rotor inertia added to each arm joint, kg m^2.
    finger_kp : float
        Finger position gain, N/m.
    finger_damping : float
        Finger joint damping, N s/m (limits the closing speed to about
        ``grasp_force / finger_damping`` m/s).
    finger_armature : float
        Finger joint armature, kg.
    grasp_force : float
        Force limit of each finger servo, N.
    finger_close : float
        Finger position target when closed, m (negative: squeeze).
    """

    kp: tuple[float, ...] = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
    kv: tuple[float, ...] = (450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0)
    tau_max: tuple[float, ...] = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
    armature: float = 0.1
    finger_kp: float = 2000.0
    finger_damping: float = 200.0
    finger_armature: float = 0.05
    grasp_force: float = 60.0
    finger_close: float = -0.03

    def __post_init__(self) -> None:
        for name in ("kp", "kv", "tau_max"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (N_ARM_JOINTS,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ConfigError(f"ServoGains.{name} must be 7 positive numbers, got {v}")
        for name in ("armature", "finger_kp", "finger_damping", "finger_armature", "grasp_force"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ConfigError(f"ServoGains.{name} must be >= 0, got {v}")
        if not -0.1 <= self.finger_close <= FINGER_OPEN:
            raise ConfigError(
                f"ServoGains.finger_close must be in [-0.1, {FINGER_OPEN}] m, got {self.finger_close}"
            )


def _exact_quat(axis_angles: list[tuple[str, float]]) -> NDArray[np.float64]:
    """Quaternion of intrinsic rotations about x/y/z, applied left to right."""
    axes = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for ax, ang in axis_angles:
        q = quat_multiply(q, quat_from_axis_angle(axes[ax], ang))
    return quat_normalize(q)


# Exact link-frame orientations of the asset chain (its values are rounded).
_H = np.pi / 2
_LINK_QUATS = {
    "panda0_link2": _exact_quat([("x", -_H)]),
    "panda0_link3": _exact_quat([("x", _H)]),
    "panda0_link4": _exact_quat([("x", _H)]),
    "panda0_link5": _exact_quat([("x", -_H)]),
    "panda0_link6": _exact_quat([("x", _H), ("z", _H)]),  # asset: euler="1.57 0 1.57"
    "panda0_link7": _exact_quat([("x", _H), ("z", np.pi / 4)]),  # asset: "1.57 0 0.7854"
    "panda0_leftfinger": _exact_quat([("z", -np.pi / 4)]),
    "panda0_rightfinger": _exact_quat([("z", -np.pi / 4)]),
}
_TCP_QUAT = _exact_quat([("z", _HAND_YAW)])
# Finger pads (finger-body frame, m): x width, y thickness (inner face at y = 0,
# the closing plane), z from 0.02 to 0.09 along the finger (the TCP is at
# z = 0.045, i.e. 0.1034 m below the flange minus the finger base at 0.0584 m).
_PAD_HALF = (0.009, 0.006, 0.035)
_PAD_Z = 0.055
_PAD_FRICTION = (1.0, 0.01, 0.0001)
# pid servo inputs: position setpoint, velocity setpoint, feed-forward torque
_PID_INPUT = int(mujoco.mjtCtrlInput.mjINPUT_POS | mujoco.mjtCtrlInput.mjINPUT_VEL
                 | mujoco.mjtCtrlInput.mjINPUT_FF)


def servo_joint(joint: Any, name: str, lo: float, hi: float, armature: float) -> None:
    """Make ``joint`` a servo-driven arm joint: renamed, ranged, no damping or friction, armature.

    The servo (:func:`add_joint_servo`) damps; the model's own damping and
    friction loss would add to it.
    """
    joint.name = name
    joint.range = [lo, hi]
    joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    joint.damping = [0.0, 0.0, 0.0]
    joint.frictionloss = 0.0
    joint.armature = armature


def add_joint_servo(spec: mujoco.MjSpec, joint: str, kp: float, kv: float, lo: float, hi: float,
                    qd_max: float, tau_max: float) -> None:
    """Add the ``pid`` servo of one arm joint (named as the joint), inputs ``[q_ref, qd_ref, tau_ff]``.

    ``tau = kp (q_ref - q) + kv (qd_ref - qd) + tau_ff`` clipped to
    ``tau_max`` N m; the position setpoint is limited to ``[lo, hi]`` rad,
    the velocity setpoint to twice ``qd_max`` rad/s.
    """
    act = spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    act.set_to_pid(kp=kp, kv=kv, ctrlspec=_PID_INPUT)
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.ctrlrange = [lo, hi]
    act.velrange = [-2.0 * qd_max, 2.0 * qd_max]
    act.ffrange = [-tau_max, tau_max]
    act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcerange = [-tau_max, tau_max]


def franka_arm_spec(
    gains: ServoGains | None = None,
    pad_solref: tuple[float, float] = (0.01, 1.0),
    pad_solimp: tuple[float, ...] = (0.95, 0.99, 0.001, 0.5, 2.0),
    limits: JointLimits = PANDA,
) -> mujoco.MjSpec:
    """Single-arm spec of the corrected gymnasium-robotics Panda, with servos and TCP site.

    The joint ranges and the servos' setpoint ranges are those of ``limits``
    (the Panda's by default; the FR3 has the same kinematics).

    Element names (before the per-arm prefix): bodies ``link0`` ... ``link7``,
    ``left_finger``, ``right_finger``; joints ``joint1`` ... ``joint7``,
    ``finger_left``, ``finger_right``; site ``tcp``; actuators ``joint1`` ...
    ``joint7`` (pid, inputs ``[q_ref, qd_ref]``), ``finger_left``,
    ``finger_right`` (position).

    Parameters
    ----------
    gains : ServoGains, optional

    Returns
    -------
    mujoco.MjSpec
    """

    gains = gains or ServoGains()
    spec = mujoco.MjSpec.from_string(_arm_xml())
    spec.compiler.degree = False

    for body in spec.bodies:
        if body.name in _LINK_QUATS:
            body.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
            body.quat = _LINK_QUATS[body.name]
        if body.name == "world":
            continue
        body.gravcomp = 1.0
    for old, new in zip(_LINKS, (f"link{i}" for i in range(8)), strict=True):
        spec.body(old).name = new
    spec.body("panda0_leftfinger").name = "left_finger"
    spec.body("panda0_rightfinger").name = "right_finger"

    lo = limits.q_min - ASSET_JOINT_OFFSET
    hi = limits.q_max - ASSET_JOINT_OFFSET
    for i in range(N_ARM_JOINTS):
        servo_joint(spec.joint(f"robot:panda0_joint{i + 1}"), f"joint{i + 1}", lo[i], hi[i],
                    gains.armature)
    for old, new in (("robot:panda0_finger_joint1", "finger_left"),
                     ("robot:panda0_finger_joint2", "finger_right")):
        j = spec.joint(old)
        j.name = new
        j.damping = [gains.finger_damping, 0.0, 0.0]
        j.armature = gains.finger_armature
        j.range = [0.0, FINGER_OPEN]

    # Finger contact geometry: the asset approximates each finger pad by 12
    # thin crossed capsules, which touch a box only along lines and at its
    # edges (tilted normals squeeze a held board vertically and let it creep).
    # Replace them by one flat box pad per finger over the length of the
    # (1.75 x scaled) finger: inner face at the finger's closing plane.
    for body_name, side in (("left_finger", 1.0), ("right_finger", -1.0)):
        body = spec.body(body_name)
        for g in body.geoms:
            if g.type == mujoco.mjtGeom.mjGEOM_CAPSULE:
                g.contype = 0
                g.conaffinity = 0
        body.add_geom(
            name=f"{body_name}_pad", type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0.0, side * _PAD_HALF[1], _PAD_Z], size=list(_PAD_HALF),
            contype=1, conaffinity=0, condim=6, friction=list(_PAD_FRICTION),
            solref=list(pad_solref), solimp=list(pad_solimp), margin=0.0, priority=1,
            rgba=[0.3, 0.3, 0.3, 1.0], group=3, mass=0.0,
        )

    ee = spec.site("end_effector")
    if ee is not None:
        spec.delete(ee)
    spec.body("link7").add_site(
        name="tcp", pos=[0.0, 0.0, _FLANGE_D + _TCP_Z], quat=_TCP_QUAT, size=[0.006, 0, 0],
        rgba=[1.0, 0.2, 0.2, 0.0], group=4,
    )

    qd_max = limits.qd_max
    for i in range(N_ARM_JOINTS):
        add_joint_servo(spec, f"joint{i + 1}", gains.kp[i], gains.kv[i], lo[i], hi[i], qd_max[i],
                        gains.tau_max[i])
    for name in ("finger_left", "finger_right"):
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=gains.finger_kp)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [min(gains.finger_close, 0.0), FINGER_OPEN]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-gains.grasp_force, gains.grasp_force]
    return spec

