"""Render a finished run: the learned skill's mean rollout as a GIF or MP4 (MuJoCo)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["render_run"]


def render_run(run_dir: str | Path, out: str | Path | None = None, *, fps: int = 20,
               width: int = 480, height: int = 360) -> Path:
    """Re-execute the learned mean of ``run_dir`` on MuJoCo and write an animation.

    The policy comes from ``policy.npz`` and the task and demonstrations from
    ``summary.json`` and ``demos.npz`` (:func:`dereps.run.load_run`, which
    checks them against the run's digests); the rollout is run on the
    MuJoCo backend whatever backend the run learned on.

    Parameters
    ----------
    run_dir : path
    out : path, optional
        ``.gif`` or ``.mp4`` (default: ``RUN_DIR/skill.gif``).
    fps : int
        Frames per second, in ``[1, dereps.limits.MAX_FPS]``.
    width, height : int
        Frame size, px (at most :data:`dereps.limits.MAX_RENDER_PIXELS` pixels).

    Returns
    -------
    Path
        The written ``.gif`` or ``.mp4``.

    Raises
    ------
    ConfigError
        ``fps``, ``width`` or ``height`` out of range, or frames beyond the
        memory limit (:func:`dereps.limits.check_render`), before the run is read.
    CheckpointError
        ``run_dir`` is not a finished run, or its task or demonstrations differ.
    """
    from dereps.errors import InvalidInputError
    from dereps.limits import check_render
    from dereps.run import load_run

    check_render(duration=0.0, fps=fps, width=width, height=height)
    path = Path(out) if out is not None else Path(run_dir) / "skill.gif"
    if path.suffix.lower() not in (".gif", ".mp4"):
        raise InvalidInputError(f"--out must end in .gif or .mp4, got {path.name!r}")
    if path.is_dir():
        raise InvalidInputError(f"--out {path} is a directory; name a .gif or .mp4 file")
    run = load_run(run_dir, backend="mujoco")
    check_render(duration=float(run.skill.task.duration), fps=fps, width=width, height=height)
    from dereps.sim.mujoco.render import save_video

    ro = run.skill.rollout(run.mean[None])
    return save_video(ro, 0, path, backend=run.skill.backend, fps=fps, width=width, height=height)
