"""Figures of a learning run (matplotlib, headless Agg backend).

* ``reward.png``      reward of the mean and sample reward with its 95 % CI per update (Fig. 6/7)
* ``metrics.png``     the task's thresholded metrics of the mean per update (Fig. 4 style)
* ``trajectories.png`` demonstrations vs learned end-effector trajectories (Fig. 9 style)
* ``skill_t*.png``    rendered frames of the learned skill (MuJoCo backend)
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dereps.atomic import atomic_savefig

__all__ = ["learning_figures", "reward_figure", "metrics_figure", "trajectory_figure",
           "is_figure_name"]

_FIGURE_NAME = re.compile(r"(reward|metrics|trajectories)\.png|skill_t[0-9]+\.[0-9]{2}s\.png")


def is_figure_name(name: str) -> bool:
    """Whether ``name`` is one :func:`learning_figures` writes (``--force`` deletes only those)."""
    return _FIGURE_NAME.fullmatch(name) is not None


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def reward_figure(path: Path, header: Sequence[str], rows: Sequence[Sequence[float]], title: str = "") -> Path:
    """Reward of the mean and sample mean reward with its 95 % CI per update."""
    plt = _plt()
    h = {k: i for i, k in enumerate(header)}
    a = np.asarray(rows, dtype=float)
    u = a[:, h["update"]]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(u, a[:, h["mean_reward"]], label="reward of the mean", color="C3")
    m, c = a[:, h["sample_reward_mean"]], a[:, h["sample_reward_ci95"]]
    ok = np.isfinite(m)
    ax.plot(u[ok], m[ok], label="sample mean reward", color="C0")
    ax.fill_between(u[ok], (m - c)[ok], (m + c)[ok], color="C0", alpha=0.25, label="95 % CI")
    ax.set_xlabel("policy update")
    ax.set_ylabel("reward")
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)
    plt.close(fig)
    return path


def metrics_figure(path: Path, header: Sequence[str], rows: Sequence[Sequence[float]],
                   thresholds: dict[str, float]) -> Path:
    """Thresholded metrics of the mean per update, log scale, with their thresholds."""
    plt = _plt()
    h = {k: i for i, k in enumerate(header)}
    a = np.asarray(rows, dtype=float)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i, (name, lim) in enumerate(thresholds.items()):
        ax.semilogy(a[:, h["update"]], np.maximum(a[:, h[name]], 1e-9), color=f"C{i}", label=name)
        ax.axhline(lim, color=f"C{i}", ls="--", lw=0.8)
    ax.set_xlabel("policy update")
    ax.set_ylabel("metric of the mean (m or rad)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)
    plt.close(fig)
    return path


def trajectory_figure(path: Path, time: np.ndarray, demos: Sequence[Any], initial: np.ndarray,
                      learned: np.ndarray, targets: Sequence[Any], labels: tuple[str, str] = ("LfD", "learned")) -> Path:
    """End-effector positions over time: demonstrations (grey), LfD mean (blue), learned (red).

    ``initial`` and ``learned`` are ``(G, A, 3)`` positions on ``time`` (s);
    target points are red stars, as in the paper's Fig. 9.  Each
    demonstration is drawn on the task's time axis as the ProMP sees it
    (:func:`dereps.demos.timing.task_time`: stretched from its first to its
    last sample onto ``time[-1]``), so it lines up with the LfD mean.
    """
    from dereps.demos.timing import task_time

    plt = _plt()
    A = learned.shape[1]
    fig, axes = plt.subplots(3, A, figsize=(4 * A, 6), sharex=True, squeeze=False)
    for a in range(A):
        for c, name in enumerate("xyz"):
            ax = axes[c, a]
            for d in demos:
                ax.plot(task_time(d, time[-1]), d.poses[:, a, c], color="0.75", lw=0.5)
            ax.plot(time, initial[:, a, c], color="C0", lw=1.5, label=labels[0])
            ax.plot(time, learned[:, a, c], color="C3", lw=1.5, label=labels[1])
            for p in targets:
                if p.arm == a:
                    ax.plot(p.time, p.pos[c], "r*", ms=9)
            ax.set_ylabel(f"arm{a} {name} (m)")
        axes[-1, a].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return path


def learning_figures(out: Path, skill: Any, demo_promp: Any, demos: Sequence[Any], weights: np.ndarray,
                     header: Sequence[str], rows: Sequence[Sequence[float]]) -> list[Path]:
    """All figures of a run into ``out/figures``."""
    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    task = skill.task
    paths = [
        reward_figure(figdir / "reward.png", header, rows, f"{task.name} ({skill.backend.name})"),
        metrics_figure(figdir / "metrics.png", header, rows, dict(task.thresholds)),
    ]
    init = skill.command(skill.promp.mean[None]).pos[0]
    learned = skill.command(weights[None]).pos[0]
    paths.append(trajectory_figure(figdir / "trajectories.png", task.time, demos, init, learned,
                                   task.targets))
    if skill.backend.name == "mujoco":
        from dereps.sim.mujoco.render import render_frame, save_png

        ro = skill.rollout(weights[None])
        times = set(task.key_times())
        if task.attitude is not None:  # grasping: also where the transport ends
            times.add(min(task.attitude.end, float(task.time[-1])))
        for t in sorted(times):
            img = render_frame(skill.backend, rollout=ro, sample=0, time=t, width=800, height=600)
            paths.append(save_png(img, figdir / f"skill_t{t:.2f}s.png"))
    return paths
