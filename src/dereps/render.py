"""Render a finished run: the learned skill's mean rollout as a GIF or MP4 (MuJoCo)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["render_run"]


def render_run(run_dir: str | Path, out: str | Path | None = None, *, fps: int = 20,
               width: int = 480, height: int = 360) -> Path:
    """Re-execute the learned mean of ``run_dir`` on MuJoCo and write an animation.

    The policy comes from ``policy.npz`` and the task and demonstrations from
    ``summary.json`` and ``demos.npz`` (:func:`dereps.run.load_run`); the
    rollout is run on the MuJoCo backend whatever backend the run learned on.

    Returns
    -------
    Path
        The written ``.gif`` or ``.mp4``.
    """
    from dereps.run import load_run
    from dereps.sim.mujoco.render import save_video

    run = load_run(run_dir, backend="mujoco")
    ro = run.skill.rollout(run.mean[None])
    path = Path(out) if out is not None else Path(run_dir) / "skill.gif"
    return save_video(ro, 0, path, backend=run.skill.backend, fps=fps, width=width, height=height)
