"""Build the MuJoCo scene of a :class:`~dereps.robots.rig.Rig` and a task :class:`~dereps.sim.scene.Scene`.

The scene is assembled programmatically with :class:`mujoco.MjSpec`; no XML
file is written.  The pieces, one concept a module:

* :mod:`dereps.sim.mujoco.franka`: the Franka Panda asset, adapted (joint
  zeros, exact link frames, the TCP, finger pads, servos):
  :func:`franka_arm_spec`, :class:`ServoGains`, :func:`official_to_asset`;
* :mod:`dereps.sim.mujoco.model_arm`: any other arm from its own MJCF/URDF,
  with the Panda's servos and :mod:`dereps.sim.mujoco.hand` (the Franka
  Hand as a tool of its own) on its flange: :func:`model_arm_spec`;
* :mod:`dereps.sim.mujoco.options`: :class:`SceneOptions`, the grasp modes;
* :mod:`dereps.sim.mujoco.layout`: :class:`SceneLayout`, :func:`index_model`
  (where each quantity lives in ``qpos``, ``ctrl`` and ``sensordata``);
* this module: :func:`build_spec` (one arm spec per rig arm, at its base
  pose, plus the task's boxes, pedestals, welds and cameras) and
  :func:`build_model` (compile and index).

Every name of the pieces is importable from here too.
"""

from __future__ import annotations

import re
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from dereps.errors import BackendError, InvalidInputError, UnknownNameError
from dereps.robots.joint_limits import PANDA
from dereps.rotations import quat_multiply, quat_normalize, quat_to_matrix
from dereps.sim.mujoco.franka import (  # noqa: F401 - re-exported: the scene's names, one place
    _FLANGE_D,
    _HAND_YAW,
    _LINKS,
    _PAD_FRICTION,
    _PAD_HALF,
    _PAD_Z,
    _PID_INPUT,
    _TCP_Z,
    ASSET_JOINT_OFFSET,
    FINGER_OPEN,
    N_ARM_JOINTS,
    ServoGains,
    asset_to_official,
    franka_arm_spec,
    franka_asset_dir,
    official_to_asset,
)
from dereps.sim.mujoco.hand import hand_body_name
from dereps.sim.mujoco.layout import SceneLayout, index_model
from dereps.sim.mujoco.model_arm import model_arm_base, model_arm_spec
from dereps.sim.mujoco.options import GRASP_MODES, SceneOptions
from dereps.sim.scene import BoxObject, Scene

__all__ = [
    "ASSET_JOINT_OFFSET",
    "N_ARM_JOINTS",
    "FINGER_OPEN",
    "official_to_asset",
    "asset_to_official",
    "franka_asset_dir",
    "franka_arm_spec",
    "ServoGains",
    "SceneOptions",
    "SceneLayout",
    "build_spec",
    "build_model",
    "hand_body_name",
    "index_model",
    "GRASP_MODES",
]

def _rig_arrays(rig: Any) -> tuple[list[tuple[str, NDArray, NDArray]], NDArray, NDArray, Any]:
    """Validated arm mounts, base pose and floating-base spec of a rig."""
    try:
        arms = [(str(a.name), np.asarray(a.pos, float), np.asarray(a.quat, float)) for a in rig.arms]
        base_pos = np.asarray(rig.base_pos, dtype=float)
        base_quat = np.asarray(rig.base_quat, dtype=float)
        floating = rig.floating
    except AttributeError as exc:
        raise InvalidInputError(f"rig must be a dereps.robots.rig.Rig, got {type(rig).__name__}") from exc
    if not arms:
        raise InvalidInputError("rig has no arms")
    for name, p, q in arms:
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise InvalidInputError(f"arm {name!r}: mount pos must be (3,), quat (4,), finite")
    if base_pos.shape != (3,) or base_quat.shape != (4,):
        raise InvalidInputError("rig base_pos must have shape (3,) and base_quat (4,)")
    return arms, base_pos, quat_normalize(base_quat), floating


def _object_world_aabb(obj: BoxObject) -> tuple[NDArray, NDArray]:
    """World axis-aligned bounding box (lo, hi) of an object's boxes at its initial pose, m."""
    R = quat_to_matrix(obj.quat)
    pos = np.asarray(obj.pos, dtype=float)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for centre, half in obj.boxes:
        c = pos + R @ np.asarray(centre, dtype=float)
        ext = np.abs(R) @ np.asarray(half, dtype=float)
        lo = np.minimum(lo, c - ext)
        hi = np.maximum(hi, c + ext)
    return lo, hi


def _object_world_com(obj: BoxObject) -> NDArray[np.float64]:
    """World centre of mass of an object's boxes (uniform density) at its initial pose, m."""
    vols = np.array([np.prod(2 * np.asarray(h, dtype=float)) for _, h in obj.boxes])
    centres = np.array([np.asarray(c, dtype=float) for c, _ in obj.boxes])
    local = (vols[:, None] * centres).sum(axis=0) / vols.sum()
    return np.asarray(obj.pos, dtype=float) + quat_to_matrix(obj.quat) @ local


def _validate_scene(scene: Scene, n_arms: int) -> None:
    if not isinstance(scene, Scene):
        raise InvalidInputError(f"scene must be a dereps.sim.scene.Scene, got {type(scene).__name__}")
    names = scene.object_names
    if len(set(names)) != len(names):
        raise InvalidInputError(f"object names must be unique, got {names}")
    for obj in scene.objects:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-.]*", obj.name) or obj.name.startswith("arm"):
            raise InvalidInputError(
                f"object name {obj.name!r} must be an identifier not starting with 'arm'"
            )
        p = np.asarray(obj.pos, dtype=float)
        q = np.asarray(obj.quat, dtype=float)
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise InvalidInputError(f"object {obj.name!r}: pos must be (3,) and quat (4,), finite")
        if np.linalg.norm(q) < 1e-9:
            raise InvalidInputError(f"object {obj.name!r}: quat must not be zero")
        if not obj.boxes:
            raise InvalidInputError(f"object {obj.name!r} has no boxes")
        for centre, half in obj.boxes:
            c = np.asarray(centre, dtype=float)
            h = np.asarray(half, dtype=float)
            if c.shape != (3,) or h.shape != (3,) or np.any(h <= 0) or not np.all(np.isfinite(c)):
                raise InvalidInputError(
                    f"object {obj.name!r}: each box is (centre (3,), half_size (3,) > 0), got {c}, {h}"
                )
        if not (np.isfinite(obj.mass) and obj.mass > 0):
            raise InvalidInputError(f"object {obj.name!r}: mass must be > 0 kg, got {obj.mass}")
    for g in scene.grasps:
        if not 0 <= int(g.arm) < n_arms:
            raise InvalidInputError(f"grasp arm index {g.arm} out of range for a rig of {n_arms} arms")
        if g.obj not in names:
            raise UnknownNameError("object", g.obj, names)
        if not (np.isfinite(g.time) and g.time >= 0):
            raise InvalidInputError(f"grasp time must be >= 0 s, got {g.time}")
    pairs = [(int(g.arm), g.obj) for g in scene.grasps]
    if len(set(pairs)) != len(pairs):
        raise InvalidInputError(f"duplicate (arm, object) grasps: {pairs}")


def _look_at_xyaxes(pos: NDArray, target: NDArray) -> list[float]:
    """Camera ``xyaxes`` looking from ``pos`` at ``target`` with world z up."""
    fwd = target - pos
    fwd = fwd / np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:
        right = np.array([0.0, -1.0, 0.0])
    right = right / np.linalg.norm(right)
    up = np.cross(right, fwd)
    return [*right, *up]



def _arm_models(rig: Any, n: int) -> list[Any]:
    """Each arm's :class:`~dereps.robots.arm_model.ArmModel`, None for a Panda."""
    return [getattr(a, "model", None) for a in getattr(rig, "arms", [None] * n)]


def build_spec(rig: Any, scene: Scene, options: SceneOptions | None = None) -> mujoco.MjSpec:
    """Assemble the full scene spec: arms, optional floating base, objects, pedestals, cameras.

    Parameters
    ----------
    rig : dereps.robots.rig.Rig
        Arms and base.  ``rig.floating`` set: the arms sit on a free-floating
        box (the spacecraft) and gravity is zero; ``rig.in_space`` (a fixed
        ``Rig.space``): zero gravity as well, the body fixed to the world.
    scene : dereps.sim.scene.Scene
        Task objects (free bodies with box geoms) and grasps.
    options : SceneOptions, optional

    Returns
    -------
    mujoco.MjSpec
        Uncompiled spec; :func:`build_model` compiles it.

    Raises
    ------
    InvalidInputError
        Bad rig or scene (shapes, names, grasp indices).
    BackendError
        Assets missing.
    ConfigError
        An arm model the scene cannot build (:func:`~dereps.sim.mujoco.model_arm.model_arm_spec`).
    """
    options = options or SceneOptions()
    arms, base_pos, base_quat, floating = _rig_arrays(rig)
    _validate_scene(scene, len(arms))
    in_space = floating is not None or bool(getattr(rig, "in_space", False))
    gravity = (np.asarray(options.gravity, dtype=float) if options.gravity is not None
               else np.zeros(3) if in_space else np.array([0.0, 0.0, -9.81]))
    spec = _new_spec(options, gravity)
    _add_stage(spec, options, gravity)
    base = _add_base(spec, base_pos, base_quat, floating)
    models = _arm_models(rig, len(arms))
    arm_bodies = _add_arms(spec, base, arms, models, rig, options)
    _add_objects(spec, scene, options)
    _add_pedestals(spec, scene, options, gravity)
    if options.grasp_mode == "weld":
        _add_welds(spec, scene, models)
    if not options.self_collision:
        _exclude_self_collisions(spec, arm_bodies)
    _add_sensors(spec, scene, models)
    _add_cameras(spec, rig, arms, base_pos, base_quat, floating)
    return spec


def _new_spec(options: SceneOptions, gravity: NDArray) -> mujoco.MjSpec:
    """An empty spec with the scene's physics and visual options."""
    spec = mujoco.MjSpec()
    spec.modelname = "dereps_scene"
    spec.compiler.degree = False
    opt = spec.option
    opt.timestep = options.timestep
    opt.integrator = {
        "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
        "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
        "euler": mujoco.mjtIntegrator.mjINT_EULER,
        "rk4": mujoco.mjtIntegrator.mjINT_RK4,
    }[options.integrator]
    opt.cone = (mujoco.mjtCone.mjCONE_ELLIPTIC if options.cone == "elliptic"
                else mujoco.mjtCone.mjCONE_PYRAMIDAL)
    opt.impratio = options.impratio
    opt.noslip_iterations = options.noslip_iterations
    opt.gravity = gravity
    spec.visual.global_.offwidth = int(options.offscreen_size[0])
    spec.visual.global_.offheight = int(options.offscreen_size[1])
    spec.visual.quality.shadowsize = 4096
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    spec.stat.extent = 2.0
    spec.stat.center = [0.4, 0.0, 0.3]
    return spec


def _add_stage(spec: mujoco.MjSpec, options: SceneOptions, gravity: NDArray) -> None:
    """Sky, lights and (under gravity, or when asked) the floor."""
    world = spec.worldbody
    spec.add_texture(name="skybox", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=[0.55, 0.65, 0.8], rgb2=[0.1, 0.12, 0.18], width=256, height=256)
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.22, 0.26, 0.3], rgb2=[0.16, 0.19, 0.22], width=512, height=512)
    mat = spec.add_material(name="grid", texrepeat=[8, 8], reflectance=0.0)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    world.add_light(name="key", pos=[1.5, -1.5, 3.0], dir=[-0.4, 0.4, -1.0],
                    diffuse=[0.7, 0.7, 0.7], specular=[0.2, 0.2, 0.2], castshadow=True)
    world.add_light(name="fill", pos=[-1.0, 1.5, 2.5], dir=[0.4, -0.4, -1.0],
                    diffuse=[0.35, 0.35, 0.35], specular=[0.0, 0.0, 0.0], castshadow=False)
    use_floor = options.floor if options.floor is not None else bool(np.any(gravity != 0))
    if use_floor:
        world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[4.0, 4.0, 0.05],
                       material="grid", contype=1, conaffinity=1, friction=[1.0, 0.005, 0.0001])


def _add_base(spec: mujoco.MjSpec, base_pos: NDArray, base_quat: NDArray, floating: Any) -> Any:
    """The rig's base body: fixed, or a free-floating box (the spacecraft)."""
    world = spec.worldbody
    base = world.add_body(name="base", pos=base_pos, quat=base_quat)
    if floating is not None:
        half = np.asarray(floating.half_size, dtype=float)
        inertia = np.asarray(floating.inertia, dtype=float)
        if half.shape != (3,) or np.any(half <= 0) or inertia.shape != (3,) or np.any(inertia <= 0):
            raise InvalidInputError("floating base needs half_size (3,) > 0 and inertia (3,) > 0")
        if not float(floating.mass) > 0:
            raise InvalidInputError(f"floating base mass must be > 0 kg, got {floating.mass}")
        base.add_freejoint(name="base/free")
        base.explicitinertial = True
        base.mass = float(floating.mass)
        base.inertia = inertia
        base.ipos = [0.0, 0.0, 0.0]
        base.iquat = [1.0, 0.0, 0.0, 0.0]
        base.add_geom(name="base/hull", type=mujoco.mjtGeom.mjGEOM_BOX, size=half,
                      rgba=[0.62, 0.66, 0.72, 1.0], contype=1, conaffinity=1, mass=0.0,
                      density=0.0)
    return base


def _add_arms(spec: mujoco.MjSpec, base: Any, arms: list, models: list, rig: Any,
              options: SceneOptions) -> list[list[str]]:
    """One arm spec per rig arm at its mount (prefix ``armI/``); each arm's body names."""
    pad_solref = options.pad_solref or (2.0 * options.timestep, 1.0)
    panda_spec: mujoco.MjSpec | None = None
    arm_bodies: list[list[str]] = []  # each arm's bodies (self-collision exclusions)
    for i, (_, pos, quat) in enumerate(arms):
        model = models[i]
        if model is None:  # a Panda: the adapted Franka asset
            if panda_spec is None:
                panda_spec = franka_arm_spec(options.gains, pad_solref, options.pad_solimp,
                                             getattr(rig, "limits", PANDA))
            arm_spec = panda_spec.copy()
            arm_bodies.append([f"link{k}" for k in range(8)] + ["left_finger", "right_finger"])
            frame = base.add_frame(pos=pos, quat=quat_normalize(quat))
        else:  # any other arm: its own model file, the Panda's actuation and hand
            arm_spec = model_arm_spec(model, options.gains, pad_solref, options.pad_solimp)
            arm_bodies.append([b.name for b in arm_spec.bodies if b.name != "world"])
            p_w, q_w = model_arm_base(model)  # the file's world in the arm's base frame
            q_m = quat_normalize(quat)
            frame = base.add_frame(pos=pos + quat_to_matrix(q_m) @ p_w,
                                   quat=quat_normalize(quat_multiply(q_m, q_w)))
        # attach a whole copy of the arm spec: bodies, actuators, defaults, meshes
        spec.attach(arm_spec, prefix=f"arm{i}/", frame=frame)
    return arm_bodies


def _add_objects(spec: mujoco.MjSpec, scene: Scene, options: SceneOptions) -> None:
    """The task's objects: free bodies of boxes."""
    world = spec.worldbody
    fric = list(options.friction)
    obj_solref = options.object_solref or (2.0 * options.timestep, 1.0)
    for obj in scene.objects:
        body = world.add_body(name=obj.name, pos=np.asarray(obj.pos, float),
                              quat=quat_normalize(obj.quat))
        body.add_freejoint(name=f"{obj.name}/free")
        vols = np.array([np.prod(2 * np.asarray(h, float)) for _, h in obj.boxes])
        for k, (centre, half) in enumerate(obj.boxes):
            body.add_geom(name=f"{obj.name}/box{k}", type=mujoco.mjtGeom.mjGEOM_BOX,
                          pos=np.asarray(centre, float), size=np.asarray(half, float),
                          mass=float(obj.mass * vols[k] / vols.sum()), rgba=list(obj.rgba),
                          friction=fric, condim=options.condim, contype=1, conaffinity=1,
                          solref=list(obj_solref), solimp=list(options.object_solimp))


def _add_pedestals(spec: mujoco.MjSpec, scene: Scene, options: SceneOptions,
                   gravity: NDArray) -> None:
    """A pedestal under each supported object, from the floor to its bottom."""
    world = spec.worldbody
    fric = list(options.friction)
    obj_solref = options.object_solref or (2.0 * options.timestep, 1.0)
    if options.supports is True and not np.any(gravity != 0):
        supported = set()  # zero gravity (a space rig): objects float where they are put
    elif options.supports is True:
        supported = set(scene.object_names)
    elif options.supports is False:
        supported = set()
    else:
        supported = set(options.supports)
        unknown = supported - set(scene.object_names)
        if unknown:
            raise UnknownNameError("object", sorted(unknown)[0], scene.object_names)
    for obj in scene.objects:
        if obj.name not in supported:
            continue
        lo, hi = _object_world_aabb(obj)
        bottom = options.support_floor_z
        if lo[2] - bottom < 1e-3:
            continue
        half_xy = 0.5 * options.support_fraction * (hi - lo)[:2]
        # centred under the centre of mass (stable), kept inside the footprint
        centre = np.clip(_object_world_com(obj)[:2], lo[:2] + half_xy, hi[:2] - half_xy)
        half_z = 0.5 * (lo[2] - bottom)
        ped = world.add_body(name=f"support/{obj.name}",
                             pos=[centre[0], centre[1], bottom + half_z])
        ped.add_geom(name=f"support/{obj.name}", type=mujoco.mjtGeom.mjGEOM_BOX,
                     size=[half_xy[0], half_xy[1], half_z], rgba=[0.45, 0.47, 0.5, 1.0],
                     friction=fric, contype=1, conaffinity=1,
                     solref=list(obj_solref), solimp=list(options.object_solimp))


def _add_welds(spec: mujoco.MjSpec, scene: Scene, models: list) -> None:
    """One inactive weld per grasp (the backend activates it at grasp time)."""
    for g in scene.grasps:
        eq = spec.add_equality(name=f"weld/arm{int(g.arm)}/{g.obj}")
        eq.type = mujoco.mjtEq.mjEQ_WELD
        eq.objtype = mujoco.mjtObj.mjOBJ_BODY
        eq.name1 = f"arm{int(g.arm)}/{hand_body_name(models[int(g.arm)])}"
        eq.name2 = g.obj
        eq.active = False
        # explicit data: the MjSpec default is not an identity relative pose
        data = np.zeros(mujoco.mjNEQDATA)
        data[6] = 1.0  # relpose quaternion w
        data[10] = 1.0  # torquescale
        eq.data = data
        eq.solref = [0.01, 1.0]


def _exclude_self_collisions(spec: mujoco.MjSpec, arm_bodies: list[list[str]]) -> None:
    """No contacts between the bodies of one arm (its links and hand)."""
    for i, links in enumerate(arm_bodies):
        for a in range(len(links)):
            for b in range(a + 1, len(links)):
                spec.add_exclude(bodyname1=f"arm{i}/{links[a]}", bodyname2=f"arm{i}/{links[b]}")


def _add_sensors(spec: mujoco.MjSpec, scene: Scene, models: list) -> None:
    """TCP poses, joint angles and speeds, fingers, object and base poses, the clock."""
    S = mujoco.mjtSensor
    O = mujoco.mjtObj
    for i in range(len(models)):
        spec.add_sensor(name=f"arm{i}/tcp_pos", type=S.mjSENS_FRAMEPOS, objtype=O.mjOBJ_SITE,
                        objname=f"arm{i}/tcp")
        spec.add_sensor(name=f"arm{i}/tcp_quat", type=S.mjSENS_FRAMEQUAT, objtype=O.mjOBJ_SITE,
                        objname=f"arm{i}/tcp")
        n_joints = N_ARM_JOINTS if models[i] is None else models[i].n_joints
        for j in range(n_joints):
            spec.add_sensor(name=f"arm{i}/q{j + 1}", type=S.mjSENS_JOINTPOS, objtype=O.mjOBJ_JOINT,
                            objname=f"arm{i}/joint{j + 1}")
        for j in range(n_joints):
            spec.add_sensor(name=f"arm{i}/qd{j + 1}", type=S.mjSENS_JOINTVEL, objtype=O.mjOBJ_JOINT,
                            objname=f"arm{i}/joint{j + 1}")
        for f in ("finger_left", "finger_right"):
            spec.add_sensor(name=f"arm{i}/{f}", type=S.mjSENS_JOINTPOS, objtype=O.mjOBJ_JOINT,
                            objname=f"arm{i}/{f}")
    # objtype XBODY: the body frame (objtype BODY would be the inertial frame)
    for obj in scene.objects:
        spec.add_sensor(name=f"{obj.name}/pos", type=S.mjSENS_FRAMEPOS, objtype=O.mjOBJ_XBODY,
                        objname=obj.name)
        spec.add_sensor(name=f"{obj.name}/quat", type=S.mjSENS_FRAMEQUAT, objtype=O.mjOBJ_XBODY,
                        objname=obj.name)
    spec.add_sensor(name="base/pos", type=S.mjSENS_FRAMEPOS, objtype=O.mjOBJ_XBODY, objname="base")
    spec.add_sensor(name="base/quat", type=S.mjSENS_FRAMEQUAT, objtype=O.mjOBJ_XBODY, objname="base")
    spec.add_sensor(name="clock", type=S.mjSENS_CLOCK)


def _add_cameras(spec: mujoco.MjSpec, rig: Any, arms: list, base_pos: NDArray, base_quat: NDArray,
                 floating: Any) -> None:
    """Fixed cameras looking at the workspace in front of the arms."""
    world = spec.worldbody
    R = quat_to_matrix(base_quat)
    mounts = np.array([base_pos + R @ p for _, p, _ in arms])
    clouds = [mounts]
    if hasattr(rig, "initial_tcp"):
        clouds.append(np.asarray(rig.initial_tcp()[0], dtype=float).reshape(-1, 3))
    pts = np.concatenate(clouds)
    centre = pts.mean(axis=0)
    if floating is None:
        centre = centre + np.array([0.0, 0.0, -0.1])
    fwd = centre - base_pos
    fwd[2] = 0.0
    if np.linalg.norm(fwd) < 0.05:
        fwd = R[:, 0].copy()
        fwd[2] = 0.0
    if np.linalg.norm(fwd) < 1e-6:
        fwd = np.array([1.0, 0.0, 0.0])
    fwd /= np.linalg.norm(fwd)
    left = np.cross([0.0, 0.0, 1.0], fwd)
    up = np.array([0.0, 0.0, 1.0])
    span = float(np.max(np.linalg.norm(pts - centre, axis=1)))
    if floating is not None:
        span = max(span, float(np.linalg.norm(np.asarray(floating.half_size, float))))
    dist = 1.0 + 1.6 * span
    views = {
        "overview": centre + dist * (0.8 * fwd - 0.5 * left + 0.55 * up),
        "front": centre + dist * (1.0 * fwd + 0.25 * up),
        "side": centre + dist * (-1.0 * left + 0.2 * up),
        "top": centre + dist * (1.2 * up + 0.01 * fwd),
    }
    for name, pos in views.items():
        world.add_camera(name=name, pos=pos, xyaxes=_look_at_xyaxes(pos, centre), fovy=45.0)



def build_model(
    rig: Any, scene: Scene, options: SceneOptions | None = None, *, visual: bool = True
) -> tuple[mujoco.MjModel, SceneLayout]:
    """Compile the scene and index it.

    Parameters
    ----------
    rig : dereps.robots.rig.Rig
    scene : dereps.sim.scene.Scene
    options : SceneOptions, optional
    visual : bool
        Keep the visual meshes (for rendering).  ``False`` discards them
        (``compiler.discardvisual``): the physics is identical and the model
        is ~40 x smaller (~1 MB instead of ~50 MB), which matters when it is
        copied per sample.

    Returns
    -------
    model : mujoco.MjModel
    layout : SceneLayout
        Identical for ``visual=True`` and ``False``.

    Raises
    ------
    BackendError
        If MuJoCo fails to compile the scene.
    """
    options = options or SceneOptions()
    spec = build_spec(rig, scene, options)
    spec.compiler.discardvisual = not visual
    try:
        model = spec.compile()
    except ValueError as exc:  # MuJoCo reports compile errors as ValueError
        raise BackendError(f"MuJoCo could not compile the scene: {exc}") from exc
    return model, index_model(model, rig, scene, options)
