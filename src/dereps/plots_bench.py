"""Figures of a benchmark, like the paper's Figs. 6-9."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dereps.atomic import atomic_savefig
from dereps.plots import _plt

__all__ = ["bench_figures", "curves", "curves_vs_rollouts", "BENCH_FIGURES"]

#: Every figure :func:`bench_figures` may write (``--force`` deletes only these).
BENCH_FIGURES = ("fig6_lfd.png", "fig7a_mechanisms.png", "fig7b_sample_reward.png",
                 "fig7c_updates_box.png", "fig8_baselines.png", "fig9_trajectories.png",
                 "rollouts.png")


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


def _median_band(ax: Any, y: np.ndarray, label: str, color: str) -> None:
    x = np.arange(y.shape[1])
    with np.errstate(all="ignore"):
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
        ax.set_xlabel("policy update")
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
            with np.errstate(all="ignore"):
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
        ax.set_xlabel("policy update")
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
            ax.set_xlabel("policy update")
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
