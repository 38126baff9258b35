"""Off-screen rendering of the MuJoCo scene (for evaluation, never inside training rollouts).

Headless rendering uses EGL (through Mesa's llvmpipe on a machine without a
GPU; a few frames per second).  ``MUJOCO_GL`` selects the OpenGL platform:
:mod:`dereps.sim.mujoco` sets it to ``"egl"`` when it is unset, before
``mujoco`` is first imported.  If EGL cannot be initialised, OSMesa is tried
(if PyOpenGL's platform is still free); otherwise a :class:`BackendError`
says what to install or set.  The renderer is a thin wrapper around
``MjrContext`` / ``mjr_render`` that owns its GL context, so the choice of
platform does not depend on the import order of ``mujoco``.

Functions
---------
render_frame
    One RGB frame of a backend's scene (initial state, an ``MjData``, a
    ``qpos`` vector, or a rollout at a given sample and time).
save_png
    Write an RGB frame as PNG.
save_video
    Render one sample of a rollout as GIF (or MP4 when imageio-ffmpeg is
    installed and the path ends in ``.mp4``).
render_closeup
    A close-up of the task's objects in a rollout, the arms translucent
    (:func:`closeup_camera`, :func:`translucent_arms`).
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from dereps.atomic import atomic_path, atomic_write_bytes
from dereps.errors import BackendError, InvalidInputError, UnknownNameError
from dereps.sim.mujoco.scene import FINGER_OPEN, SceneLayout
from dereps.sim.rollout import Rollout

__all__ = ["Renderer", "render_frame", "save_png", "save_video", "qpos_from_rollout",
           "closeup_camera", "translucent_arms", "render_closeup"]

_GL_ERRORS: list[str] = []


def _context_class() -> Any:
    """GLContext class of the first headless platform that imports: MUJOCO_GL, then osmesa."""
    want = os.environ.get("MUJOCO_GL", "egl").lower().strip() or "egl"
    order = [want] + [p for p in ("egl", "osmesa") if p != want]
    errors = []
    for platform in order:
        try:
            if platform == "egl":
                from mujoco.egl import GLContext
            elif platform == "osmesa":
                from mujoco.osmesa import GLContext
            elif platform == "glfw":
                from mujoco.glfw import GLContext
            else:
                errors.append(f"{platform}: unsupported platform")
                continue
            return GLContext, platform
        except Exception as exc:  # ImportError, OSError, RuntimeError from ctypes/PyOpenGL
            errors.append(f"{platform}: {exc}")
    raise BackendError(
        "no OpenGL platform for off-screen rendering could be loaded ("
        + "; ".join(errors)
        + "). Install EGL and Mesa (Debian: apt-get install libegl1 libgl1-mesa-dri) and "
        "set MUJOCO_GL=egl, or install libosmesa6 and set MUJOCO_GL=osmesa, before "
        "starting Python."
    )


class Renderer:
    """Off-screen renderer of one model at a fixed size (owns its GL context).

    Parameters
    ----------
    model : mujoco.MjModel
        Model with visual geoms (``MujocoBackend.render_model``).
    width, height : int
        Image size, px; at most the model's off-screen buffer
        (``SceneOptions.offscreen_size``).

    Notes
    -----
    Use as a context manager or call :meth:`close`; the GL context is not
    thread safe (render from one thread).
    """

    def __init__(self, model: mujoco.MjModel, width: int = 640, height: int = 480) -> None:
        width, height = int(width), int(height)
        if width < 1 or height < 1:
            raise InvalidInputError(f"image size must be positive, got {width} x {height}")
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise InvalidInputError(
                f"image {width} x {height} exceeds the off-screen buffer "
                f"{model.vis.global_.offwidth} x {model.vis.global_.offheight}; "
                "raise SceneOptions.offscreen_size"
            )
        cls, self.platform = _context_class()
        try:
            self._gl = cls(width, height)
            self._gl.make_current()
        except Exception as exc:
            raise BackendError(
                f"could not create a {self.platform} OpenGL context ({exc}); with MUJOCO_GL=egl "
                "Mesa's EGL (libegl1, libgl1-mesa-dri) must be installed"
            ) from exc
        self.model = model
        self.width, self.height = width, height
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        self._scn = mujoco.MjvScene(model, maxgeom=10000)
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._cam = mujoco.MjvCamera()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._buf = np.empty((height, width, 3), dtype=np.uint8)

    def _set_camera(self, camera: str | int | dict) -> None:
        if isinstance(camera, dict):
            unknown = set(camera) - {"lookat", "distance", "azimuth", "elevation"}
            if unknown:
                raise UnknownNameError("free-camera key", sorted(unknown)[0],
                                       ("lookat", "distance", "azimuth", "elevation"))
            self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            self._cam.lookat[:] = np.asarray(camera.get("lookat", (0.4, 0.0, 0.2)), dtype=float)
            self._cam.distance = float(camera.get("distance", 2.0))
            self._cam.azimuth = float(camera.get("azimuth", 150.0))
            self._cam.elevation = float(camera.get("elevation", -30.0))
            return
        if isinstance(camera, str):
            cid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cid < 0:
                names = [self.model.camera(i).name for i in range(self.model.ncam)]
                raise UnknownNameError("camera", camera, names)
        else:
            cid = int(camera)
            if not 0 <= cid < self.model.ncam:
                raise InvalidInputError(f"camera id {cid} out of range [0, {self.model.ncam})")
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = cid

    def render(self, data: mujoco.MjData, camera: str | int | dict = "overview") -> NDArray[np.uint8]:
        """RGB image (H, W, 3) uint8 of ``data`` (kinematics must be up to date).

        ``camera``: a fixed camera's name or id, or a free camera given as a
        dict with ``lookat`` (3,) m, ``distance`` m, ``azimuth`` and
        ``elevation`` (degrees, MuJoCo's convention).
        """
        if self._gl is None:
            raise BackendError("renderer is closed")
        self._set_camera(camera)
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, data, self._opt, self._pert, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scn)
        mujoco.mjr_render(self._rect, self._scn, self._con)
        mujoco.mjr_readPixels(self._buf, None, self._rect, self._con)
        return np.flipud(self._buf).copy()

    def close(self) -> None:
        """Free the GL resources."""
        if getattr(self, "_gl", None) is not None:
            self._gl.make_current()
            self._con.free()
            self._gl.free()
            self._gl = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass


def qpos_from_rollout(
    model: mujoco.MjModel, layout: SceneLayout, rollout: Rollout, sample: int, step: int,
    base_qpos: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """``qpos`` (nq,) of record step ``step`` of sample ``sample`` of a rollout.

    Arm joints (mapped to asset angles), fingers (``rollout.info["finger_pos"]``
    when present, else open), object poses and the floating base pose are
    taken from the record; everything else from ``base_qpos`` (default
    ``model.qpos0``).
    """
    if rollout.n_arms != layout.n_arms:
        raise InvalidInputError(f"rollout has {rollout.n_arms} arms, the scene {layout.n_arms}")
    if not 0 <= sample < rollout.n_samples:
        raise InvalidInputError(f"sample {sample} out of range [0, {rollout.n_samples})")
    qpos = np.array(model.qpos0 if base_qpos is None else base_qpos, dtype=float)
    for a in range(layout.n_arms):
        n = layout.n_joints[a]
        qpos[layout.arm_qpos[a, :n]] = (rollout.joint_pos[sample, step, a, :n]
                                        - layout.joint_offset[a, :n])  # asset angles
    fingers = rollout.info.get("finger_pos") if isinstance(rollout.info, dict) else None
    if fingers is not None:
        qpos[layout.finger_qpos] = np.asarray(fingers)[sample, step]
    else:
        qpos[layout.finger_qpos] = FINGER_OPEN
    for o, name in enumerate(layout.object_names):
        if name in rollout.object_names:
            j = rollout.object_names.index(name)
            a = layout.object_qpos[o]
            qpos[a:a + 3] = rollout.object_pos[sample, step, j]
            qpos[a + 3:a + 7] = rollout.object_quat[sample, step, j]
    if layout.floating:
        a = layout.base_qpos
        qpos[a:a + 3] = rollout.base_pos[sample, step]
        qpos[a + 3:a + 7] = rollout.base_quat[sample, step]
    return qpos


def _resolve(target: Any) -> tuple[mujoco.MjModel, SceneLayout | None, NDArray | None]:
    """(render model, layout, initial qpos) of a backend or a model."""
    if isinstance(target, mujoco.MjModel):
        return target, None, None
    model = getattr(target, "render_model", None)
    layout = getattr(target, "layout", None)
    if model is None or layout is None:
        raise InvalidInputError(
            f"render target must be a MujocoBackend or a mujoco.MjModel, got {type(target).__name__}"
        )
    q0 = np.asarray(target.initial_qpos(), dtype=float)
    return model, layout, q0


def render_frame(
    target: Any,
    state: Any = None,
    *,
    rollout: Rollout | None = None,
    sample: int = 0,
    time: float | None = None,
    width: int = 640,
    height: int = 480,
    camera: str | int | dict = "overview",
    renderer: Renderer | None = None,
) -> NDArray[np.uint8]:
    """Render one frame.

    Parameters
    ----------
    target : MujocoBackend or mujoco.MjModel
        What to render.  A backend renders its full-visual model.
    state : mujoco.MjData or array_like (nq,), optional
        State to show; default (backend only) the initial scene.  Ignored
        when ``rollout`` is given.
    rollout : Rollout, optional
        Show sample ``sample`` of this rollout at the record step closest to
        ``time`` (s; default the last step).  Needs a backend target.
    sample : int
    time : float, optional
    width, height : int
        Image size, px.
    camera : str, int or dict
        Camera name (``"overview"``, ``"front"``, ``"side"``, ``"top"``), id,
        or a free camera (see :meth:`Renderer.render`).
    renderer : Renderer, optional
        Reuse an open renderer of the same model and size (faster).

    Returns
    -------
    ndarray of uint8, shape (height, width, 3)
    """
    model, layout, q0 = _resolve(target)
    data = mujoco.MjData(model)
    if rollout is not None:
        if layout is None:
            raise InvalidInputError("rendering a rollout needs the backend, not a bare model")
        step = rollout.step_at(rollout.time[-1] if time is None else float(time))
        data.qpos[:] = qpos_from_rollout(model, layout, rollout, int(sample), step, q0)
    elif isinstance(state, mujoco.MjData):
        data = state
    elif state is not None:
        qpos = np.asarray(state, dtype=float)
        if qpos.shape != (model.nq,):
            raise InvalidInputError(f"state must be an MjData or qpos of shape ({model.nq},), "
                                    f"got {qpos.shape}")
        data.qpos[:] = qpos
    elif q0 is not None:
        data.qpos[:] = q0
    mujoco.mj_forward(model, data)
    if renderer is not None:
        if renderer.model is not model or (renderer.width, renderer.height) != (width, height):
            raise InvalidInputError("renderer was made for another model or size")
        return renderer.render(data, camera)
    with Renderer(model, width, height) as r:
        return r.render(data, camera)


def closeup_camera(centres: Any, radii: Any = 0.0, *, fovy: float = 45.0, margin: float = 1.6,
                   min_distance: float = 0.15, azimuth: float = 150.0,
                   elevation: float = -20.0) -> dict[str, Any]:
    """A free camera (:meth:`Renderer.render`) that frames spheres around ``centres``.

    The camera looks at the mean of ``centres`` from the distance at which
    the smallest sphere about that point holding every sphere
    (``|centre_i - lookat| + radius_i``) fills ``1 / margin`` of the vertical
    field of view: ``distance = margin * r / sin(fovy / 2)``, at least
    ``min_distance``.

    Parameters
    ----------
    centres : array_like, shape (N, 3)
        Points to frame, m, world frame (N >= 1).
    radii : float or array_like, shape (N,)
        Their radii, m (>= 0).
    fovy : float
        The camera's vertical field of view, degrees (``model.vis.global_.fovy``).
    margin : float
        >= 1: room around the spheres.
    min_distance : float
        m; keeps the camera outside a tiny object.
    azimuth, elevation : float
        View direction, degrees (MuJoCo's convention).

    Returns
    -------
    dict
        ``lookat`` (3,) m, ``distance`` m, ``azimuth``, ``elevation``.
    """
    c = np.asarray(centres, dtype=float)
    if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] < 1 or not np.all(np.isfinite(c)):
        raise InvalidInputError(f"centres must be finite points of shape (N, 3), N >= 1, got {c.shape}")
    r = np.broadcast_to(np.asarray(radii, dtype=float), c.shape[:1])
    if np.any(~np.isfinite(r)) or np.any(r < 0):
        raise InvalidInputError("radii must be finite and >= 0")
    if not (0.0 < fovy < 180.0 and margin >= 1.0 and min_distance >= 0.0):
        raise InvalidInputError(f"need 0 < fovy < 180, margin >= 1 and min_distance >= 0, got "
                                f"{fovy}, {margin}, {min_distance}")
    lookat = c.mean(axis=0)
    reach = float(np.max(np.linalg.norm(c - lookat, axis=1) + r))
    distance = max(min_distance, margin * reach / np.sin(np.radians(fovy) / 2.0))
    return {"lookat": lookat, "distance": float(distance), "azimuth": float(azimuth),
            "elevation": float(elevation)}


def translucent_arms(model: mujoco.MjModel, alpha: float = 0.25) -> mujoco.MjModel:
    """A copy of ``model`` whose arm, hand and finger geoms have opacity ``alpha``.

    The geoms of the bodies named ``arm<i>/...`` (:mod:`dereps.sim.mujoco.scene`
    prefixes every arm's bodies so) get the colour of their material (or
    their own) with alpha ``min(alpha, current)``: the parts they hold show
    through them.  ``model`` is not changed.

    Parameters
    ----------
    model : mujoco.MjModel
    alpha : float
        Opacity in [0, 1].
    """
    import copy

    if not 0.0 <= alpha <= 1.0:
        raise InvalidInputError(f"alpha must be in [0, 1], got {alpha}")
    out = copy.deepcopy(model)
    arm_bodies = {b for b in range(out.nbody) if re.match(r"arm[0-9]+/", out.body(b).name)}
    for g in range(out.ngeom):
        if int(out.geom_bodyid[g]) not in arm_bodies:
            continue
        mat = int(out.geom_matid[g])
        rgba = np.array(out.mat_rgba[mat] if mat >= 0 else out.geom_rgba[g], dtype=float)
        rgba[3] = min(alpha, float(out.geom_rgba[g][3]), rgba[3])
        out.geom_rgba[g] = rgba  # a non-default geom rgba overrides the material's
    return out


def render_closeup(backend: Any, rollout: Rollout, time: float, *, sample: int = 0,
                   alpha: float = 0.25, width: int = 640, height: int = 480,
                   azimuth: float = 150.0, elevation: float = -20.0,
                   model: mujoco.MjModel | None = None) -> NDArray[np.uint8]:
    """A close-up of the task's objects at ``time`` (s) of a rollout, the arms translucent.

    The camera (:func:`closeup_camera`) frames every object's geoms (their
    centres and bounding radii ``geom_rbound``) at the record step closest
    to ``time``; without objects it frames the TCPs.  The arms are drawn
    with opacity ``alpha`` (:func:`translucent_arms`), so that a part the
    grippers hold (a peg in its groove at t2) is seen.

    Parameters
    ----------
    backend : MujocoBackend
    rollout : Rollout
    time : float
    sample : int
    alpha : float
    width, height : int
        Image size, px.
    azimuth, elevation : float
        View direction, degrees.
    model : mujoco.MjModel, optional
        A translucent copy made before (:func:`translucent_arms` of
        ``backend.render_model``), to render several instants faster.

    Returns
    -------
    ndarray of uint8, shape (height, width, 3)
    """
    base, layout, q0 = _resolve(backend)
    if layout is None:
        raise InvalidInputError("render_closeup needs the backend, not a bare model")
    m = translucent_arms(base, alpha) if model is None else model
    data = mujoco.MjData(m)
    data.qpos[:] = qpos_from_rollout(m, layout, rollout, int(sample), rollout.step_at(float(time)), q0)
    mujoco.mj_forward(m, data)
    bodies = set(int(b) for b in np.atleast_1d(layout.object_body))
    geoms = [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in bodies]
    if geoms:
        centres, radii = data.geom_xpos[geoms], m.geom_rbound[geoms]
    else:
        centres, radii = data.site_xpos[np.atleast_1d(layout.tcp_site)], 0.05
    cam = closeup_camera(centres, radii, fovy=float(m.vis.global_.fovy), azimuth=azimuth,
                         elevation=elevation)
    with Renderer(m, width, height) as r:
        return r.render(data, cam)


def save_png(image: NDArray[np.uint8], path: str | os.PathLike) -> Path:
    """Write an RGB image (H, W, 3) uint8 as PNG; returns the path."""
    import imageio.v3 as iio

    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise InvalidInputError(f"image must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
    return atomic_write_bytes(Path(path), iio.imwrite("<bytes>", img, extension=".png"))


def save_video(
    rollout: Rollout,
    sample: int,
    path: str | os.PathLike,
    *,
    backend: Any,
    fps: float = 20.0,
    width: int = 480,
    height: int = 360,
    camera: str | int | dict = "overview",
    speed: float = 1.0,
) -> Path:
    """Render sample ``sample`` of ``rollout`` as an animation.

    Parameters
    ----------
    rollout : Rollout
    sample : int
    path : path
        ``.gif`` (imageio + Pillow) or ``.mp4`` (needs imageio-ffmpeg).
    backend : MujocoBackend
        The backend that produced the rollout (provides the model).
    fps : float
        Frames per second of the file.
    width, height : int
        Frame size, px.
    camera : str, int or dict
    speed : float
        Playback speed relative to simulated time.

    Returns
    -------
    Path
    """
    import imageio.v2 as iio2
    import imageio.v3 as iio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise InvalidInputError(f"video path must end in .gif or .mp4, got {path.name!r}")
    if not (fps > 0 and speed > 0):
        raise InvalidInputError(f"fps and speed must be > 0, got {fps}, {speed}")
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as exc:
            raise BackendError("MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg); "
                               "or write a .gif") from exc
    model, layout, q0 = _resolve(backend)
    if layout is None:
        raise InvalidInputError("save_video needs the backend, not a bare model")
    duration = float(rollout.time[-1])
    n = max(2, int(np.floor(duration / speed * fps)) + 1)
    times = np.linspace(0.0, duration, n)
    frames = []
    data = mujoco.MjData(model)
    with Renderer(model, width, height) as r:
        for t in times:
            data.qpos[:] = qpos_from_rollout(model, layout, rollout, int(sample),
                                             rollout.step_at(t), q0)
            mujoco.mj_forward(model, data)
            frames.append(r.render(data, camera))
    # atomic: a full disk or a kill leaves the previous file, never a truncated one
    if suffix == ".gif":
        return atomic_write_bytes(path, iio.imwrite("<bytes>", np.stack(frames), extension=".gif",
                                                    duration=1000.0 / fps, loop=0))
    with atomic_path(path, keep_suffix=True) as tmp, \
            iio2.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8) as w:
        for f in frames:
            w.append_data(f)  # type: ignore[attr-defined]
    return path
