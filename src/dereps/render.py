"""Render a finished run: the learned skill's mean rollout as a GIF or MP4 (MuJoCo)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dereps.errors import CheckpointError, ConfigError

__all__ = ["render_run"]


def render_run(run_dir: str | Path, out: str | Path | None = None, *, fps: int = 20,
               width: int = 480, height: int = 360) -> Path:
    """Re-execute the learned mean of ``run_dir`` on MuJoCo and write an animation.

    The policy comes from ``policy.npz`` and the task and demonstrations from
    ``summary.json`` and ``demos.npz``; the rollout is run on the MuJoCo
    backend whatever backend the run learned on.

    Returns
    -------
    Path
        The written ``.gif`` or ``.mp4``.
    """
    import dataclasses

    from dereps.demos.io import load_demonstrations
    from dereps.learn import LearnConfig, build_skill
    from dereps.sim.mujoco.render import save_video

    run = Path(run_dir)
    try:
        summary = json.loads((run / "summary.json").read_text())
        with np.load(run / "policy.npz", allow_pickle=False) as z:
            mean = np.array(z["mean"])
    except (OSError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{run} is not a finished run directory ({exc})") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("config"), dict):
        got = type(summary.get("config") if isinstance(summary, dict) else summary).__name__
        raise CheckpointError(f"{run}/summary.json was not written by dereps learn (its "
                              f"{'config' if isinstance(summary, dict) else 'content'} is a "
                              f"JSON {got}, not an object)")
    missing = [k for k in ("task", "backend", "n_basis") if k not in summary["config"]]
    if missing:  # the defaults would silently render another run
        raise CheckpointError(f"{run}/summary.json: its config lacks {', '.join(missing)}")
    cfg = LearnConfig.from_json(summary["config"])
    cfg = dataclasses.replace(cfg, backend="mujoco")
    demos = load_demonstrations(run / "demos.npz")
    skill, _, _, _ = build_skill(cfg, demos)
    if mean.shape != (skill.promp.dim,):
        raise ConfigError(f"policy.npz mean has shape {mean.shape}, expected ({skill.promp.dim},)")
    ro = skill.rollout(mean[None])
    path = Path(out) if out is not None else run / "skill.gif"
    return save_video(ro, 0, path, backend=skill.backend, fps=fps, width=width, height=height)
