"""Figures of a learning run (matplotlib, headless Agg backend).

* ``reward.png``       cost of the mean (``reward_supremum - reward``, log axis) and the
  sample mean cost with its 95 % CI per update (Fig. 6/7)
* ``metrics.png``      the task's thresholded metrics of the mean per update, each
  threshold labelled (Fig. 4 style)
* ``trajectories.png`` demonstrations, LfD and learned TCP positions and rotation
  from the start, with t1/t2 marks and the targets (Fig. 9 style)
* ``skill.png``        3-D picture of the skill: TCP paths, objects at t1/t2 (runs on
  a backend other than MuJoCo)
* ``skill_t*.png``     rendered frames of the learned skill (MuJoCo backend)
* ``closeup_t*.png``   close-up renders of the parts at the key instants, the arms
  translucent (MuJoCo backend)
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.atomic import atomic_savefig

__all__ = ["learning_figures", "reward_figure", "metrics_figure", "trajectory_figure",
           "skill_figure", "is_figure_name", "update_ticks", "threshold_label", "spans_decades",
           "key_instants", "rotation_from_start", "box_corners"]

_FIGURE_NAME = re.compile(r"(reward|metrics|trajectories|skill)\.png"
                          r"|(skill|closeup)_t[0-9]+\.[0-9]{2}s\.png")


def is_figure_name(name: str) -> bool:
    """Whether ``name`` is one :func:`learning_figures` writes (``--force`` deletes only those)."""
    return _FIGURE_NAME.fullmatch(name) is not None


def update_ticks(last: int, max_ticks: int = 8) -> list[int]:
    """Integer tick positions ``0, s, 2s, ... <= last`` for an axis of policy updates.

    The step ``s`` is the smallest of 1, 2, 5, 10, 20, 50, ... that gives at
    most ``max_ticks`` ticks.

    Parameters
    ----------
    last : int
        Last update on the axis (>= 0).
    max_ticks : int
        Most ticks (>= 2).
    """
    last, max_ticks = int(last), int(max_ticks)
    if last < 0 or max_ticks < 2:
        raise ValueError(f"need last >= 0 and max_ticks >= 2, got {last}, {max_ticks}")
    step, k = 1, 0
    while last // step + 1 > max_ticks:
        k += 1
        step = (1, 2, 5)[k % 3] * 10 ** (k // 3)
    return list(range(0, last + 1, step))


def _set_update_axis(ax: Any, last: float) -> None:
    """Integer update ticks on ``ax``'s x axis from 0 to ``last``."""
    n = max(int(math.ceil(last)), 1)
    ax.set_xticks(update_ticks(n))
    ax.set_xlim(0, n)
    ax.set_xlabel("policy update")


_UNITS = (("_rad", "rad"), ("_m", "m"), ("_s", "s"))


def threshold_label(name: str | Sequence[str], value: float) -> str:
    """The label of a threshold line: ``"dock_error_m <= 0.002 m"`` (value to 3 digits).

    ``name`` is a metric or several with the same threshold (joined by
    ``", "``).  The unit is read from the names (``_m`` metres, ``_rad``
    radians, ``_s`` seconds), shown when they agree.
    """
    names = [name] if isinstance(name, str) else list(name)
    units = {next((u for suffix, u in _UNITS if n.endswith(suffix)), "") for n in names}
    unit = units.pop() if len(units) == 1 else ""
    return f"{', '.join(names)} \u2264 {value:.3g}" + (f" {unit}" if unit else "")


def spans_decades(values: ArrayLike, decades: float = 1.0) -> bool:
    """Whether the positive finite ``values`` span at least ``decades`` powers of ten.

    Zeros, negatives and NaN are ignored; fewer than two positive values
    span nothing.
    """
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v) & (v > 0)]
    if v.size < 2:
        return False
    return bool(np.log10(v.max() / v.min()) >= decades)


def _log_floor(values: ArrayLike) -> float:
    """A positive floor below the positive finite ``values`` (what a log axis clips to)."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v) & (v > 0)]
    return float(v.min()) / 10.0 if v.size else 1e-12


def key_instants(task: Any) -> list[tuple[float, str]]:
    """The task's key instants, sorted: ``[(t1, "t1 grasp, grip"), (t2, "t2 dock"), ...]``.

    An instant is a grasp time (``task.scene.grasps[i].time``) or a target
    time (``task.targets[i].time``); each is named ``t1``, ``t2``, ... in time
    order, followed by what happens then (``grasp`` and the targets' labels).

    Returns
    -------
    list of (float, str)
        Time, s, and label.
    """
    what: dict[float, list[str]] = {}
    for g in task.scene.grasps:
        what.setdefault(float(g.time), []).append("grasp")
    for p in task.targets:
        what.setdefault(float(p.time), []).append(p.label)
    out = []
    for i, t in enumerate(sorted(what)):
        words = list(dict.fromkeys(what[t]))  # distinct, first seen first
        out.append((t, f"t{i + 1} " + ", ".join(words)))
    return out


def rotation_from_start(quat: ArrayLike) -> NDArray[np.float64]:
    """Rotation angle from the first orientation, rad in ``[0, pi]``, shape ``(T, ...)``.

    Parameters
    ----------
    quat : array_like, shape (T, ..., 4)
        Orientations over time (w, x, y, z).
    """
    from dereps.rotations import quat_angle

    q = np.asarray(quat, dtype=float)
    if q.ndim < 2 or q.shape[-1] != 4:
        raise ValueError(f"quat must have shape (T, ..., 4), got {q.shape}")
    return quat_angle(q[:1], q)


def box_corners(pos: ArrayLike, quat: ArrayLike, centre: ArrayLike, half: ArrayLike) -> NDArray[np.float64]:
    """World corners ``(8, 3)``, m, of a box of an object at pose (``pos``, ``quat``).

    ``centre`` and ``half`` (3,) are the box's centre and half sizes in the
    object's body frame, m (:class:`dereps.sim.scene.BoxObject`).  Corner
    ``i`` has the sign ``-`` or ``+`` of bit 2, 1, 0 of ``i`` along x, y, z.
    """
    from dereps.rotations import quat_to_matrix

    signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=float) * 2 - 1
    local = np.asarray(centre, dtype=float) + signs * np.asarray(half, dtype=float)
    return np.asarray(pos, dtype=float) + local @ quat_to_matrix(quat).T


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def reward_figure(path: Path, header: Sequence[str], rows: Sequence[Sequence[float]], title: str = "",
                  *, supremum: float | None = None) -> Path:
    """The cost of the mean and the sample mean cost with its 95 % CI per update.

    Parameters
    ----------
    path : Path
        The PNG to write.
    header, rows
        ``history.csv``: columns ``update``, ``mean_reward``,
        ``sample_reward_mean`` and ``sample_reward_ci95`` (NaN before the
        first update's samples).
    title : str
    supremum : float, optional
        The task's best reward (:attr:`dereps.tasks.spec.TaskSpec.reward_supremum`:
        0 for an assembly, 1 for a grasp).  Given, the figure shows the cost
        ``supremum - reward`` on a log axis (a cost of the mean near 0 stays
        readable beside samples thousands of times worse); the CI band is
        clipped below at a tenth of the smallest positive cost.  None: the
        reward on a linear axis.
    """
    plt = _plt()
    h = {k: i for i, k in enumerate(header)}
    a = np.asarray(rows, dtype=float)
    u = a[:, h["update"]]
    mean_r, m, c = a[:, h["mean_reward"]], a[:, h["sample_reward_mean"]], a[:, h["sample_reward_ci95"]]
    ok = np.isfinite(m)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if supremum is None:
        ax.plot(u, mean_r, label="reward of the mean", color="C3")
        ax.plot(u[ok], m[ok], label="sample mean reward", color="C0")
        ax.fill_between(u[ok], (m - c)[ok], (m + c)[ok], color="C0", alpha=0.25, label="95 % CI")
        ax.set_ylabel("reward")
    else:
        cost_mean, cost_m = supremum - mean_r, supremum - m
        floor = _log_floor(np.concatenate([cost_mean, cost_m]))
        ax.plot(u, np.maximum(cost_mean, floor), label="cost of the mean", color="C3")
        ax.plot(u[ok], np.maximum(cost_m, floor)[ok], label="sample mean cost", color="C0")
        ax.fill_between(u[ok], np.maximum(cost_m - c, floor)[ok], np.maximum(cost_m + c, floor)[ok],
                        color="C0", alpha=0.25, label="95 % CI of the sample mean")
        ax.set_yscale("log")
        ax.set_ylabel("cost, -reward" if supremum == 0 else f"cost, {supremum:g} - reward")
    _set_update_axis(ax, u.max() if u.size else 1)
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)
    plt.close(fig)
    return path


def metrics_figure(path: Path, header: Sequence[str], rows: Sequence[Sequence[float]],
                   thresholds: dict[str, float]) -> Path:
    """The thresholded metrics of the mean per update, each threshold line labelled.

    The y axis is logarithmic when the metrics and thresholds span a decade
    or more (:func:`spans_decades`; zeros are then drawn at a tenth of the
    smallest positive value), else linear.  Each distinct threshold value is
    one dashed line labelled with :func:`threshold_label` of its metrics
    (in the metric's colour when it is one; neighbouring labels at
    alternate ends of the axis).
    """
    plt = _plt()
    h = {k: i for i, k in enumerate(header)}
    a = np.asarray(rows, dtype=float)
    u = a[:, h["update"]]
    names = [k for k in thresholds if k in h]
    vals = np.concatenate([a[:, h[k]] for k in names] + [np.array([thresholds[k] for k in names], float)])
    log = spans_decades(vals)
    floor = _log_floor(vals)
    fig, ax = plt.subplots(figsize=(8, 3.8))
    colour = {name: f"C{i % 10}" for i, name in enumerate(names)}
    for name in names:
        y = np.maximum(a[:, h[name]], floor) if log else a[:, h[name]]
        ax.plot(u, y, color=colour[name], label=name)
    by_value: dict[float, list[str]] = {}
    for name in names:
        by_value.setdefault(float(thresholds[name]), []).append(name)
    for j, lim in enumerate(sorted(by_value)):  # neighbours' labels at alternate ends
        group = by_value[lim]
        c = colour[group[0]] if len(group) == 1 else "0.35"
        ax.axhline(lim, color=c, ls="--", lw=0.8)
        ax.text(0.99 if j % 2 == 0 else 0.01, lim, threshold_label(group, lim),
                transform=ax.get_yaxis_transform(), color=c, fontsize=7,
                ha="right" if j % 2 == 0 else "left", va="bottom")
    if log:
        ax.set_yscale("log")
    _set_update_axis(ax, u.max() if u.size else 1)
    ax.set_ylabel("metric of the mean")
    ax.set_title("thresholded metrics of the mean (dashed: thresholds)", fontsize=9)
    if names:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)
    plt.close(fig)
    return path


def trajectory_figure(path: Path, time: np.ndarray, demos: Sequence[Any], initial: np.ndarray,
                      learned: np.ndarray, targets: Sequence[Any], labels: tuple[str, str] = ("LfD", "learned"),
                      *, initial_quat: np.ndarray | None = None, learned_quat: np.ndarray | None = None,
                      instants: Sequence[tuple[float, str]] = ()) -> Path:
    """TCP positions (and rotation) over time: demonstrations, LfD mean, learned, targets.

    Parameters
    ----------
    path : Path
    time : ndarray, shape (G,)
        Command time grid, s.
    demos : sequence of Demonstration
        Drawn grey, each on the task's time axis as the ProMP sees it
        (:func:`dereps.demos.timing.task_time`: stretched from its first to
        its last sample onto ``time[-1]``), so they line up with the LfD mean.
    initial, learned : ndarray, shape (G, A, 3)
        TCP positions of the LfD mean (blue) and the learned mean (red), m.
    targets : sequence of TargetPoint
        Red stars at their time and position, as in the paper's Fig. 9.
    labels : (str, str)
        Legend names of ``initial`` and ``learned``.
    initial_quat, learned_quat : ndarray, shape (G, A, 4), optional
        TCP orientations (w, x, y, z); given (both), a fourth row shows each
        arm's rotation angle from its start, deg (:func:`rotation_from_start`).
    instants : sequence of (float, str)
        Key instants (:func:`key_instants`): a dotted vertical line and its
        label on every panel.
    """
    from matplotlib.lines import Line2D

    from dereps.demos.timing import task_time

    plt = _plt()
    A = learned.shape[1]
    rot = initial_quat is not None and learned_quat is not None
    n_rows = 4 if rot else 3
    fig, axes = plt.subplots(n_rows, A, figsize=(4 * A, 2 * n_rows + 0.6), sharex=True, squeeze=False)
    for a in range(A):
        for c in range(n_rows):
            ax = axes[c, a]
            if c < 3:
                for d in demos:
                    ax.plot(task_time(d, time[-1]), d.poses[:, a, c], color="0.75", lw=0.5)
                ax.plot(time, initial[:, a, c], color="C0", lw=1.5)
                ax.plot(time, learned[:, a, c], color="C3", lw=1.5)
                for p in targets:
                    if p.arm == a:
                        ax.plot(p.time, p.pos[c], "r*", ms=9)
                ax.set_ylabel(f"arm{a} {'xyz'[c]} (m)")
            else:
                for d in demos:
                    ax.plot(task_time(d, time[-1]), np.degrees(rotation_from_start(d.poses[:, a, 3:7])),
                            color="0.75", lw=0.5)
                for q, colour in ((initial_quat, "C0"), (learned_quat, "C3")):
                    ax.plot(time, np.degrees(rotation_from_start(np.asarray(q)[:, a])), color=colour,
                            lw=1.5)
                ax.set_ylabel(f"arm{a} rotation\nfrom start (deg)")
            for t, label in instants:
                ax.axvline(t, color="0.4", ls=":", lw=0.8)
                if c == 0:
                    ax.text(t, 1.02, label.split(" ")[0], transform=ax.get_xaxis_transform(),
                            ha="center", va="bottom", fontsize=8, color="0.3")
        axes[-1, a].set_xlabel("time (s)")
    handles = [Line2D([], [], color="0.75", lw=0.8, label=f"demonstrations ({len(demos)})"),
               Line2D([], [], color="C0", lw=1.5, label=labels[0]),
               Line2D([], [], color="C3", lw=1.5, label=labels[1])]
    if len(targets):
        handles.append(Line2D([], [], color="r", marker="*", ls="", ms=9, label="targets"))
    handles += [Line2D([], [], color="0.4", ls=":", lw=0.8, label=f"{label} ({t:g} s)")
                for t, label in instants]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), fontsize=8,
               frameon=False)
    n_leg = -(-len(handles) // 4)
    fig.tight_layout(rect=(0.0, 0.045 * n_leg * 6 / (2 * n_rows + 0.6), 1.0, 1.0))
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return path


#: The 12 edges of a box, as pairs of :func:`box_corners` indices (corners one bit apart).
_BOX_EDGES = tuple((i, i | b) for i in range(8) for b in (1, 2, 4) if not i & b)


def skill_figure(path: Path, rollout: Any, scene: Any, instants: Sequence[tuple[float, str]],
                 targets: Sequence[Any] = (), sample: int = 0, title: str = "") -> Path:
    """A 3-D picture of a skill: every arm's TCP path and the objects at the key instants.

    Parameters
    ----------
    path : Path
    rollout : Rollout
        Its ``ee_pos`` (K, G, A, 3) draws the TCP paths, its ``object_pos``
        and ``object_quat`` place the objects.
    scene : Scene
        The objects' boxes (:class:`dereps.sim.scene.BoxObject`).
    instants : sequence of (float, str)
        Key instants (:func:`key_instants`): the objects are drawn at each
        (faint at the first, solid at the last), and the TCPs are marked.
    targets : sequence of TargetPoint
        Red stars.
    sample : int
        Which rollout of the batch.
    """
    from matplotlib.lines import Line2D
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    plt = _plt()
    ee = np.asarray(rollout.ee_pos)[sample]  # (G, A, 3)
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    handles = []
    for a in range(ee.shape[1]):
        ax.plot(ee[:, a, 0], ee[:, a, 1], ee[:, a, 2], color=f"C{a}", lw=1.5)
        ax.scatter(*ee[0, a], color=f"C{a}", marker="o", s=20)
        handles.append(Line2D([], [], color=f"C{a}", lw=1.5, label=f"arm{a} TCP (o start)"))
    pts = [ee.reshape(-1, 3)]
    n = len(instants)
    for j, (t, label) in enumerate(instants):
        step = rollout.step_at(t)
        alpha = 0.9 if j == n - 1 else 0.35
        for o in scene.objects:
            if o.name not in rollout.object_names:
                continue
            k = rollout.object_names.index(o.name)
            pos, quat = rollout.object_pos[sample, step, k], rollout.object_quat[sample, step, k]
            rgb = tuple(o.rgba[:3])
            for centre, half in o.boxes:
                c = box_corners(pos, quat, centre, half)
                pts.append(c)
                ax.add_collection3d(Line3DCollection([c[[i0, i1]] for i0, i1 in _BOX_EDGES],
                                                     colors=[(*rgb, alpha)], linewidths=1.0))
        for a in range(ee.shape[1]):
            ax.text(*ee[step, a], " " + label.split(" ")[0], fontsize=8, color="0.2")
        handles.append(Line2D([], [], color="0.3", alpha=alpha, lw=1.0,
                              label=f"objects at {label} ({t:g} s)"))
    for p in targets:
        ax.scatter(*p.pos, color="r", marker="*", s=60)
    if len(targets):
        handles.append(Line2D([], [], color="r", marker="*", ls="", ms=9, label="targets"))
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    ax.set_box_aspect(tuple(np.maximum(hi - lo, 1e-3)))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title, fontsize=9)
    ax.legend(handles=handles, fontsize=7, loc="upper left")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return path


def learning_figures(out: Path, skill: Any, demo_promp: Any, demos: Sequence[Any], weights: np.ndarray,
                     header: Sequence[str], rows: Sequence[Sequence[float]], *,
                     rollout: Any = None) -> list[Path]:
    """All figures of a run into ``out/figures``.

    ``rollout``: the rollout of ``weights`` (computed when not given).
    MuJoCo runs get rendered frames (``skill_t*.png``) and close-ups of the
    parts (``closeup_t*.png``) at the key instants; other backends a 3-D
    picture of the skill (``skill.png``).
    """
    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    task = skill.task
    name = f"{task.name} ({skill.backend.name})"
    paths = [
        reward_figure(figdir / "reward.png", header, rows, name, supremum=task.reward_supremum),
        metrics_figure(figdir / "metrics.png", header, rows, dict(task.thresholds)),
    ]
    instants = key_instants(task)
    init = skill.command(skill.promp.mean[None])
    learned = skill.command(weights[None])
    paths.append(trajectory_figure(figdir / "trajectories.png", task.time, demos, init.pos[0],
                                   learned.pos[0], task.targets, initial_quat=init.quat[0],
                                   learned_quat=learned.quat[0], instants=instants))
    ro = skill.rollout(weights[None]) if rollout is None else rollout
    if skill.backend.name != "mujoco":
        paths.append(skill_figure(figdir / "skill.png", ro, task.scene, instants, task.targets,
                                  title=f"learned skill, {name}"))
        return paths
    from dereps.sim.mujoco.render import render_closeup, render_frame, save_png

    times = set(task.key_times())
    if task.attitude is not None:  # grasping: also where the transport ends
        times.add(min(task.attitude.end, float(task.time[-1])))
    for t in sorted(times):
        img = render_frame(skill.backend, rollout=ro, sample=0, time=t, width=800, height=600)
        paths.append(save_png(img, figdir / f"skill_t{t:.2f}s.png"))
    for t in task.key_times():
        img = render_closeup(skill.backend, ro, t, width=800, height=600)
        paths.append(save_png(img, figdir / f"closeup_t{t:.2f}s.png"))
    return paths
