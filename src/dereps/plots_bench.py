"""Figures of a benchmark, like the paper's Figs. 6-9.

Written for every benchmark (any methods):

* ``fig_cost.png``     cost of the mean (``reward_supremum - reward``, log axis) per
  update, median and IQR over the seeds, per method (Fig. 6/7 style)
* ``fig_success.png``  success rate against rollouts: the share of seeds that met the
  thresholds within that many rollouts, per method
* ``fig_metrics.png``  each thresholded metric of every run's final mean, per method,
  with its threshold
* ``rollouts.png``     cost of the mean against rollouts, per method

Written when the benchmark holds the paper's groups of methods:
``fig6_lfd.png``, ``fig7a_mechanisms.png``, ``fig7b_sample_reward.png``,
``fig7c_updates_box.png``, ``fig8_baselines.png``, ``fig9_trajectories.png``.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from dereps.atomic import atomic_savefig
from dereps.plots import _log_floor, _plt, _set_update_axis, spans_decades, threshold_label

__all__ = ["bench_figures", "curves", "curves_vs_rollouts", "success_rate_at", "BENCH_FIGURES"]

#: Every figure :func:`bench_figures` may write (``--force`` deletes only these).
BENCH_FIGURES = ("fig6_lfd.png", "fig7a_mechanisms.png", "fig7b_sample_reward.png",
                 "fig7c_updates_box.png", "fig8_baselines.png", "fig9_trajectories.png",
                 "rollouts.png", "fig_cost.png", "fig_success.png", "fig_metrics.png")


def curves(records: list[dict[str, Any]], column: str, max_updates: int) -> np.ndarray:
    """``column`` per update for each run, ``(runs, max_updates + 1)``.

    A run that stopped at its threshold keeps its last value (its policy no
    longer changes).
    """
    out = np.full((len(records), max_updates + 1), np.nan)
    for i, r in enumerate(records):
        h = r["history"]
        if not h["rows"] or column not in h["header"]:
            continue
        a = np.asarray(h["rows"], dtype=float)
        u = a[:, h["header"].index("update")].astype(int)
        v = a[:, h["header"].index(column)]
        out[i, u] = v
        last = u.max()
        out[i, last + 1:] = v[-1]
        # fill any gaps forward
        for j in range(1, last + 1):
            if np.isnan(out[i, j]):
                out[i, j] = out[i, j - 1]
    return out


def curves_vs_rollouts(records: list[dict[str, Any]], column: str, grid: np.ndarray) -> np.ndarray:
    """``column`` of each run at the rollout counts ``grid``, ``(runs, grid.size)``.

    A run's value at ``n`` rollouts is the one of its last update that had
    spent at most ``n`` (NaN before its first row); after its last update it
    keeps its last value (stopped at the threshold, its policy no longer
    changes; a run that ran out of budget is NaN beyond it).
    """
    out = np.full((len(records), grid.size), np.nan)
    for i, r in enumerate(records):
        h = r["history"]
        if not h["rows"] or column not in h["header"] or "rollouts" not in h["header"]:
            continue
        a = np.asarray(h["rows"], dtype=float)
        n = a[:, h["header"].index("rollouts")]
        v = a[:, h["header"].index(column)]
        idx = np.searchsorted(n, grid, side="right") - 1
        ok = idx >= 0
        out[i, ok] = v[idx[ok]]
        if r.get("updates_to_threshold") is None:
            out[i, grid > n[-1]] = np.nan
    return out


def success_rate_at(rollouts_to_threshold: list[float | None], grid: np.ndarray) -> np.ndarray:
    """Share of runs that met the thresholds within ``grid`` rollouts, ``(grid.size,)``.

    ``rollouts_to_threshold``: per run, the rollouts it had spent when it met
    the thresholds, None for a run that never did (it counts in the
    denominator, never in the numerator).  An empty list gives zeros.
    """
    g = np.asarray(grid, dtype=float)
    if not rollouts_to_threshold:
        return np.zeros(g.size)
    n = np.array([np.inf if v is None else float(v) for v in rollouts_to_threshold])
    return (n[:, None] <= g[None, :]).mean(axis=0)


def _rollouts_at_threshold(results: dict[str, Any], m: str) -> list[float | None]:
    """Per run of method ``m``: rollouts spent when it met the thresholds (None: never)."""
    mm = results["methods"][m]
    values = (mm.get("rollouts_to_threshold") or {}).get("values") or [None] * len(mm["runs"])
    return [v if r.get("updates_to_threshold") is not None and "error" not in r else None
            for r, v in zip(mm["runs"], values, strict=False)]


def _task_of(results: dict[str, Any]) -> Any:
    """The benchmark's task (for its thresholds and reward supremum), None if unreadable."""
    from dereps.errors import DerepsError
    from dereps.tasks.spec import load_task

    try:
        return load_task(results.get("task_file") or results["task"])
    except (DerepsError, OSError, KeyError):
        return None


def _last_update(records: dict[tuple[str, int], dict[str, Any]]) -> int:
    """The last update any run recorded (0 when none made one)."""
    last = 0
    for r in records.values():
        h = r["history"]
        if h["rows"] and "update" in h["header"]:
            last = max(last, int(max(row[h["header"].index("update")] for row in h["rows"])))
    return last


def _generic_figures(out: Path, results: dict[str, Any], records: dict[tuple[str, int], dict[str, Any]],
                     plt: Any) -> list[Path]:
    """``fig_cost.png``, ``fig_success.png`` and ``fig_metrics.png`` (any methods)."""
    methods = list(results["methods"])
    task = _task_of(results)
    rewards = [row[r["history"]["header"].index("mean_reward")] for r in records.values()
               if r["history"]["rows"] and "mean_reward" in r["history"]["header"]
               for row in r["history"]["rows"]]
    sup = task.reward_supremum if task is not None else (0.0 if all(x <= 0 for x in rewards) else None)
    last = _last_update(records)
    paths = []

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for i, m in enumerate(methods):
        recs = _by_method(records, m)
        y = curves(recs, "mean_reward", last)
        if sup is not None:
            y = np.maximum(sup - y, _log_floor(sup - np.asarray(rewards, dtype=float)))
        no_updates = all(len(r["history"]["rows"]) <= 1 for r in recs)
        _median_band(ax, y, f"{m} (no updates)" if no_updates else m, f"C{i % 10}")
    if sup is not None:
        ax.set_yscale("log")
        ax.set_ylabel("cost of the mean, -reward" if sup == 0 else f"cost of the mean, {sup:g} - reward")
    else:
        ax.set_ylabel("reward of the mean")
    _set_update_axis(ax, max(last, 1))
    ax.set_title(f"median and IQR over {results['seeds']} seeds", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, out / "fig_cost.png", dpi=120)
    plt.close(fig)
    paths.append(out / "fig_cost.png")

    at = {m: _rollouts_at_threshold(results, m) for m in methods}
    spent = [float(r.get("rollouts") or 0) for mm in results["methods"].values() for r in mm["runs"]]
    top = max([1.0, *spent, *(v for vs in at.values() for v in vs if v is not None)])
    log_x = top >= 100
    grid = np.unique(np.concatenate([np.geomspace(1.0, top, 400) if log_x else np.linspace(0.0, top, 400),
                                     [v for vs in at.values() for v in vs if v is not None]]))
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for i, m in enumerate(methods):
        rate = success_rate_at(at[m], grid)
        ax.step(grid, 100 * rate, where="post", color=f"C{i % 10}",
                label=f"{m} ({100 * results['methods'][m]['success_rate']:.0f} %)")
    if log_x:
        ax.set_xscale("log")
    ax.set_ylim(-3, 103)
    ax.set_xlabel("rollouts")
    ax.set_ylabel("runs that met the thresholds (%)")
    ax.set_title(f"success rate against rollouts ({results['seeds']} seeds per method)", fontsize=9)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    atomic_savefig(fig, out / "fig_success.png", dpi=120)
    plt.close(fig)
    paths.append(out / "fig_success.png")

    thresholds = dict(task.thresholds) if task is not None else {}
    names = [k for k in thresholds if any(k in r["metrics"] for r in records.values())]
    if not names:  # the task is unreadable: its position errors
        names = sorted({k for r in records.values() for k in r["metrics"]
                        if k.endswith("error_m") and "arm" not in k})
    if names:
        ncol = min(len(names), 4)
        nrow = -(-len(names) // ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(1.0 + (0.9 * len(methods) + 1.0) * ncol, 3.2 * nrow),
                                 squeeze=False)
        for j, name in enumerate(names):
            ax = axes[j // ncol, j % ncol]
            per = [[r["metrics"][name] for r in _by_method(records, m)
                    if name in r["metrics"] and r["metrics"][name] is not None] for m in methods]
            flat = np.array([v for vs in per for v in vs] + ([thresholds[name]] if name in thresholds else []),
                            dtype=float)
            log = spans_decades(flat)
            floor = _log_floor(flat)
            for i, vs in enumerate(per):
                v = np.asarray(vs, dtype=float)
                if log:
                    v = np.maximum(v, floor)
                x = i + np.linspace(-0.15, 0.15, v.size) if v.size > 1 else np.full(v.size, float(i))
                ax.plot(x, v, "o", color=f"C{i % 10}", ms=3, alpha=0.6)
                if v.size:
                    ax.plot([i - 0.3, i + 0.3], [np.median(v)] * 2, color="k", lw=1.5)
            if name in thresholds:
                ax.axhline(thresholds[name], color="0.35", ls="--", lw=0.8)
                ax.text(0.99, thresholds[name], threshold_label(name, thresholds[name]),
                        transform=ax.get_yaxis_transform(), ha="right", va="bottom", fontsize=6,
                        color="0.3")
            if log:
                ax.set_yscale("log")
            ax.set_xticks(range(len(methods)), methods, rotation=30, ha="right", fontsize=7)
            ax.set_xlim(-0.6, len(methods) - 0.4)
            ax.set_title(name, fontsize=8)
        for j in range(len(names), nrow * ncol):
            axes[j // ncol, j % ncol].set_visible(False)
        fig.suptitle("final metrics of the mean, every run (bar: median; dashed: threshold)", fontsize=9)
        fig.tight_layout()
        atomic_savefig(fig, out / "fig_metrics.png", dpi=120)
        plt.close(fig)
        paths.append(out / "fig_metrics.png")
    return paths


def _median_band(ax: Any, y: np.ndarray, label: str, color: str) -> None:
    x = np.arange(y.shape[1])
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: no run there
        med = np.nanmedian(y, axis=0)
        lo, hi = np.nanpercentile(y, 25, axis=0), np.nanpercentile(y, 75, axis=0)
    ax.plot(x, med, color=color, label=label)
    ax.fill_between(x, lo, hi, color=color, alpha=0.2)


def _by_method(records: dict[tuple[str, int], dict[str, Any]], m: str) -> list[dict[str, Any]]:
    return [r for (mm, _), r in sorted(records.items()) if mm == m]


def bench_figures(out: Path, results: dict[str, Any], records: dict[tuple[str, int], dict[str, Any]]) -> list[Path]:
    """Write the figures whose methods are part of the benchmark."""
    plt = _plt()
    U = results["max_updates"]
    methods = list(results["methods"])
    paths = []

    def fig_rewards(name: str, group: list[str], title: str, column: str = "mean_reward") -> None:
        have = [m for m in group if m in methods]
        if len(have) < 2 or (name.startswith("fig6") and not any(m.endswith("-nolfd") for m in have)):
            return
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for i, m in enumerate(have):
            _median_band(ax, curves(_by_method(records, m), column, U), m, f"C{i}")
        _set_update_axis(ax, U)
        ax.set_ylabel("reward of the mean" if column == "mean_reward" else column)
        ax.set_title(title + f" (median and IQR over {results['seeds']} seeds)", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        atomic_savefig(fig, out / name, dpi=120)
        plt.close(fig)
        paths.append(out / name)

    # reward of the mean against rollouts (what costs physics time), every method
    spent = [row[r["history"]["header"].index("rollouts")] for r in records.values()
             if r["history"]["rows"] and "rollouts" in r["history"]["header"]
             for row in r["history"]["rows"][-1:]]
    if spent:
        grid = np.linspace(0.0, max(spent), 200)
        fig, ax = plt.subplots(figsize=(6, 3.6))
        negative = all(row[r["history"]["header"].index("mean_reward")] <= 0 for r in records.values()
                       if r["history"]["rows"] and "mean_reward" in r["history"]["header"]
                       for row in r["history"]["rows"])
        for i, m in enumerate(methods):
            y = curves_vs_rollouts(_by_method(records, m), "mean_reward", grid)
            if negative:
                y = -y
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: no run there
                med = np.nanmedian(y, axis=0)
                lo, hi = np.nanpercentile(y, 25, axis=0), np.nanpercentile(y, 75, axis=0)
            ax.plot(grid, med, color=f"C{i}", label=m)
            ax.fill_between(grid, lo, hi, color=f"C{i}", alpha=0.2)
        ax.set_xlabel("rollouts")
        ax.set_ylabel("cost of the mean, -reward" if negative else "reward of the mean")
        if negative:
            ax.set_yscale("log")
        ax.set_title(f"median and IQR over {results['seeds']} seeds", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        atomic_savefig(fig, out / "rollouts.png", dpi=120)
        plt.close(fig)
        paths.append(out / "rollouts.png")

    if records:
        paths += _generic_figures(out, results, records, plt)
    fig_rewards("fig6_lfd.png", ["dereps", "dereps-nolfd", "reps", "reps-nolfd"], "with and without LfD")
    mech = ["reps", "reps+revisit", "reps+expand", "reps+buffer", "dereps"]
    fig_rewards("fig7a_mechanisms.png", mech, "search mechanisms")

    have = [m for m in mech if m in methods]
    if have:
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for i, m in enumerate(have):
            recs = _by_method(records, m)
            mean = curves(recs, "sample_reward_mean", U)
            ci = curves(recs, "sample_reward_ci95", U)
            with np.errstate(all="ignore"):
                mm, cc = np.nanmean(mean, axis=0), np.nanmean(ci, axis=0)
            x = np.arange(U + 1)
            ax.plot(x, mm, color=f"C{i}", label=m)
            ax.fill_between(x, mm - cc, mm + cc, color=f"C{i}", alpha=0.2)
        _set_update_axis(ax, U)
        ax.set_ylabel("sample mean reward (95 % CI)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        atomic_savefig(fig, out / "fig7b_sample_reward.png", dpi=120)
        plt.close(fig)
        paths.append(out / "fig7b_sample_reward.png")

        fig, ax = plt.subplots(figsize=(1.3 * len(methods) + 2, 3.6))
        vals = [results["methods"][m]["updates_to_threshold"]["values"] for m in methods]
        ax.boxplot(vals)
        ax.set_xticks(range(1, len(methods) + 1),
                      [f"{m}\n{100 * results['methods'][m]['success_rate']:.0f} %" for m in methods],
                      fontsize=7)
        ax.set_ylabel("updates to threshold")
        ax.axhline(U, color="0.5", ls=":", lw=0.8)
        fig.tight_layout()
        atomic_savefig(fig, out / "fig7c_updates_box.png", dpi=120)
        plt.close(fig)
        paths.append(out / "fig7c_updates_box.png")

    cmp_ = [m for m in ["dereps", "dapg", "prompt", "cmaes"] if m in methods]
    if len(cmp_) >= 2:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
        pos_metric = next((k for k in ("dock_error_m", "grasp_error_m", "grip_error_m")
                           if any(k in r["metrics"] for r in records.values())), None)
        for i, m in enumerate(cmp_):
            recs = _by_method(records, m)
            _median_band(axes[0], curves(recs, "mean_reward", U), m, f"C{i}")
            if pos_metric:
                _median_band(axes[1], curves(recs, pos_metric, U), m, f"C{i}")
        axes[0].set_ylabel("reward of the mean")
        axes[1].set_ylabel(f"{pos_metric} of the mean")
        axes[1].set_yscale("log")
        for ax in axes:
            _set_update_axis(ax, U)
            ax.legend(fontsize=8)
        fig.tight_layout()
        atomic_savefig(fig, out / "fig8_baselines.png", dpi=120)
        plt.close(fig)
        paths.append(out / "fig8_baselines.png")

    traj = [m for m in ["dereps", "dapg", "cmaes", "prompt"] if m in methods and (m, 0) in records
            and records[(m, 0)].get("trajectory") is not None]
    if traj:
        fig, axes = plt.subplots(1, len(traj), figsize=(4.5 * len(traj), 4), squeeze=False)
        for j, m in enumerate(traj):
            ax = axes[0, j]
            rec = records[(m, 0)]
            t = np.asarray(rec["trajectory"])
            ti = rec.get("initial_trajectory")
            for a in range(t.shape[1]):
                if ti is not None:
                    ti_a = np.asarray(ti)[:, a]
                    ax.plot(ti_a[:, 1], ti_a[:, 2], color="C0", lw=1.2,
                            label="LfD (demonstrations' ProMP)" if a == 0 else None)
                ax.plot(t[:, a, 1], t[:, a, 2], color="C3", label="learned" if a == 0 else None)
            ax.set_title(f"{m}, seed 0", fontsize=9)
            ax.set_xlabel("y (m)")
            ax.set_ylabel("z (m)")
            ax.legend(fontsize=7)
        fig.tight_layout()
        atomic_savefig(fig, out / "fig9_trajectories.png", dpi=120)
        plt.close(fig)
        paths.append(out / "fig9_trajectories.png")
    return paths
