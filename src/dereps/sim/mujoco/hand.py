"""The Franka Hand as a tool of its own: a :class:`mujoco.MjSpec` to mount on any arm's flange.

An arm of another maker (:mod:`dereps.sim.mujoco.model_arm`) gets the gripper
the Panda has: the hand of the adapted Panda asset of
:mod:`dereps.sim.mujoco.franka` (its hand geometry, the two fingers with their
flat pads, finger servos and grasp force, and the TCP site), so that a mixed
rig grips with one gripper and every grasp of a task means the same on every
arm.  :func:`franka_hand_spec` takes that part of the Panda spec and roots it
at the *hand frame* ``H``:

* origin on the hand's mounting face (the Panda's flange), z along the
  fingers, the fingers closing along y (the Panda's ``RotZ(-pi/4)`` of the
  hand about its flange is folded into ``H``);
* the TCP site ``tcp`` at ``(0, 0, HAND_TCP_Z)`` with the identity
  orientation (Franka's TCP: 0.1034 m beyond the flange);
* the finger slide joints ``finger_left`` / ``finger_right`` and their
  position actuators, as on the Panda.

In the Panda's link-7 frame ``H = TransZ(0.107) RotZ(-pi/4)``, so the hand
below is the Panda's, bitwise the same bodies and geoms, placed by the
inverse of that transform.
"""

from __future__ import annotations

import mujoco

from dereps.robots.joint_limits import PANDA
from dereps.rotations import quat_from_axis_angle
from dereps.sim.mujoco.franka import _FLANGE_D, _HAND_YAW, _TCP_Z, ServoGains, franka_arm_spec

__all__ = ["HAND_TCP_Z", "HAND_BODY", "franka_hand_spec", "hand_body_name", "strip_prefix"]

#: TCP of the Franka Hand beyond its mounting face, along its z axis, m.
HAND_TCP_Z = _TCP_Z
#: Name of the hand's root body (its frame is the hand frame H).
HAND_BODY = "hand"

# link-7 geoms that are the arm's, not the hand's (the Panda asset puts both on link 7)
_LINK7_MESHES = ("link7_viz", "link7_col")
_PREFIX = "hand/"  # attach prefix, stripped again from the element names


def franka_hand_spec(
    gains: ServoGains | None = None,
    pad_solref: tuple[float, float] = (0.01, 1.0),
    pad_solimp: tuple[float, ...] = (0.95, 0.99, 0.001, 0.5, 2.0),
) -> mujoco.MjSpec:
    """The Franka Hand, rooted at its hand frame, with finger servos and TCP site.

    Parameters
    ----------
    gains : ServoGains, optional
        The finger gains, damping, armature, grasp force and closing target
        are used (the arm gains are not).
    pad_solref, pad_solimp : tuple of float
        Contact parameters of the finger pads (:func:`franka_arm_spec`).

    Returns
    -------
    mujoco.MjSpec
        World body -> body ``hand`` (the hand frame, no geometry) -> body
        ``hand_link7`` (the Panda's link-7 frame: hand geometry, site ``tcp``)
        -> bodies ``left_finger``, ``right_finger``; joints
        ``finger_left``, ``finger_right``; actuators of the same names.
    """
    panda = franka_arm_spec(gains, pad_solref, pad_solimp, PANDA)
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    hand = spec.worldbody.add_body(name=HAND_BODY, gravcomp=1.0)  # as every Panda body
    link7 = hand.add_frame().attach_body(panda.body("link7"), _PREFIX, "")
    # link 7 in H: (TransZ(d) RotZ(yaw))^-1 = TransZ(-d) RotZ(-yaw) (z rotation and shift commute)
    link7.pos = [0.0, 0.0, -_FLANGE_D]
    link7.quat = quat_from_axis_angle([0.0, 0.0, 1.0], -_HAND_YAW)
    spec.delete(spec.actuator(_PREFIX + "joint7"))
    spec.delete(spec.joint(_PREFIX + "joint7"))
    for g in list(link7.geoms):
        if g.meshname in {_PREFIX + m for m in _LINK7_MESHES}:
            spec.delete(g)
    link7.name = "hand_link7"
    strip_prefix(spec, _PREFIX)
    return spec


def hand_body_name(model: object) -> str:
    """The body of an arm that carries its hand and TCP site, unprefixed.

    ``link7`` for a Panda (``model`` None: the Franka asset, whose hand sits
    on link 7), :data:`HAND_BODY` for an arm from its model file.
    """
    return "link7" if model is None else HAND_BODY


def strip_prefix(spec: mujoco.MjSpec, prefix: str) -> None:
    """Drop ``prefix`` from element names and actuator targets, in place.

    ``attach_body`` needs a prefix (an empty one makes MuJoCo warn); the
    scene looks its elements up by their plain names.
    """
    for group in (spec.bodies, spec.joints, spec.actuators, spec.sites, spec.geoms):
        for el in group:
            if el.name.startswith(prefix):
                el.name = el.name[len(prefix):]
    for act in spec.actuators:  # targets are names
        if act.target.startswith(prefix):
            act.target = act.target[len(prefix):]
