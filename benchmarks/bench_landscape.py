"""A line through the reward landscape of a learning run, at its last checkpoint.

Loads the search distribution ``N(mu, Sigma)`` of ``RUN/checkpoint.npz``
(written by ``dereps learn --out RUN``), draws one direction
``u = L z`` (``L L^T = Sigma``, ``z ~ N(0, I)`` from ``--seed``) and rolls out
``mu + s u`` for ``--points`` values of ``s`` evenly spaced in ``[-1, 1]``
(``s`` in units of the search distribution's own spread, sigma).  It prints
the reward and every thresholded metric per point, and the largest change of
one metric (``--metric``, default the first thresholded) between neighbouring points: a smooth landscape
changes little between neighbours, a landscape with steps (a different
contact outcome) changes a lot.

The rollouts use the run's own backend and configuration; a MuJoCo run needs
``MUJOCO_GL=egl`` only if it renders, which this does not.

Usage::

    .venv/bin/python benchmarks/bench_landscape.py RUN [--points 21] [--seed 5] [--threads 1] \\
        [--metric attitude_max_rad]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from dereps.checkpoint import load_checkpoint  # noqa: E402
from dereps.demos.io import load_demonstrations  # noqa: E402
from dereps.learn import LearnConfig, build_skill  # noqa: E402
from dereps.search.gaussian import robust_cholesky  # noqa: E402
from dereps.tasks.reward import metric_names  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a run directory of `dereps learn --out`")
    ap.add_argument("--points", type=int, default=21, help="points on the line (>= 3)")
    ap.add_argument("--seed", type=int, default=5, help="seed of the direction")
    ap.add_argument("--threads", type=int, default=1, help="MuJoCo physics threads")
    ap.add_argument("--metric", default=None, help="metric of the step report (default: the first thresholded)")
    args = ap.parse_args()
    if args.points < 3:
        ap.error("--points must be >= 3")

    state, meta = load_checkpoint(args.run / "checkpoint.npz")
    cfg = LearnConfig.from_json(meta["config"])
    if cfg.backend == "mujoco":
        cfg = dataclasses.replace(cfg, threads=args.threads)
    demos_file = args.run / "demos.npz"
    demos = load_demonstrations(demos_file) if demos_file.is_file() else None
    skill, _, _, _ = build_skill(cfg, demos)

    names = list(skill.task.thresholds)
    metric = args.metric or names[0]
    if metric not in metric_names(skill.task):
        ap.error(f"--metric must be one of {', '.join(metric_names(skill.task))}, got {metric!r}")

    mean, cov = state["search.mean"], state["search.cov"]  # (D,), (D, D)
    L, _ = robust_cholesky(cov)
    u = L @ np.random.default_rng(args.seed).standard_normal(mean.size)  # (D,)
    s = np.linspace(-1.0, 1.0, args.points)  # (P,), in sigma
    ev, _ = skill.evaluate(mean[None] + s[:, None] * u[None])
    print(f"run {args.run} ({cfg.task} on {cfg.backend}), update {int(state['search.updates'])}, "
          f"direction seed {args.seed}")
    print("| s (sigma) | reward | " + " | ".join(names) + " |")
    print("|---" * (2 + len(names)) + "|")
    for i, si in enumerate(s):
        cells = " | ".join(f"{ev.metrics[n][i]:.4e}" for n in names)
        print(f"| {si:+.2f} | {ev.rewards[i]:.6f} | {cells} |")
    step = np.abs(np.diff(ev.metrics[metric]))
    k = int(np.argmax(step))
    print(f"largest change of {metric} between neighbours: {step[k]:.4e} "
          f"(s {s[k]:+.2f} -> {s[k + 1]:+.2f}); median change {np.median(step):.4e}")


if __name__ == "__main__":
    main()
