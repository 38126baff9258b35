"""Rollouts to threshold of the Gauss-Newton search for several settings (how its defaults were chosen).

Runs the learning loop's protocol (test the initial mean, then per update
``K`` samples, one rollout of the new mean, one more when the trust region
restores the previous mean) directly on the optimiser, without run
directories, and prints one line per setting: successes and the rollouts
each seed needed (``inf``: not within ``--max-rollouts``).

    python benchmarks/sweep_gauss_newton.py --task assembly --backend mujoco --seeds 0 1 2 \\
        --setting n_rollouts=40,reuse=1 --setting n_rollouts=60

Each ``--setting`` is a comma-separated list of
:class:`dereps.search.GaussNewtonConfig` fields over the base
``kl_bound=2, cov_rate=0.2, trust_region=False, trim=4``.  The results of
the sweeps are in ``docs/results/gauss-newton.md``.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from dereps.learn import LearnConfig
from dereps.learn.build import build_skill
from dereps.search.gauss_newton import GaussNewton, GaussNewtonConfig

BASE = dict(kl_bound=2.0, cov_rate=0.2, trust_region=False, trim=4.0)


def _value(text: str) -> object:
    """``true``/``false``, an integer, a number or a name (``weighting=press``)."""
    t = text.strip().lower()
    if t in ("true", "false"):
        return t == "true"
    for kind in (int, float):
        try:
            return kind(t)
        except ValueError:
            pass
    return t


def _setting(text: str) -> dict[str, object]:
    """``"k=v,k=v"`` as a dict of typed values."""
    return {k.strip(): _value(v) for k, v in (item.split("=") for item in filter(None, text.split(",")))}


def rollouts_to_threshold(task: str, backend: str, seed: int, config: GaussNewtonConfig,
                          max_rollouts: int) -> float:
    """Rollouts until the mean meets the task's thresholds (inf: not within ``max_rollouts``)."""
    skill, _, _, prior = build_skill(LearnConfig.for_task(task, backend=backend, seed=seed, threads=1))
    opt = GaussNewton(prior, config)
    rng = np.random.default_rng(np.random.default_rng(seed).integers(2**63))
    ev, _ = skill.evaluate(opt.mean[None])
    opt.tell_mean(ev.rewards[0])
    n = 1
    while n < max_rollouts:
        W = opt.ask(rng)
        e, _ = skill.evaluate(W)
        opt.tell(W, e.rewards, e.residuals)
        ev, _ = skill.evaluate(opt.mean[None])
        n += W.shape[0] + 1
        if not opt.tell_mean(ev.rewards[0]):
            ev, _ = skill.evaluate(opt.mean[None])
            n += 1
        if ev.success[0]:
            return float(n)
    return float("inf")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="assembly")
    ap.add_argument("--backend", default="kinematic")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--max-rollouts", type=int, default=2500)
    ap.add_argument("--setting", action="append", default=[])
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    for text in args.setting or [""]:
        kw = {**BASE, **_setting(text)}
        cfg = GaussNewtonConfig(**kw)  # type: ignore[arg-type]
        r = np.array([rollouts_to_threshold(args.task, args.backend, s, cfg, args.max_rollouts)
                      for s in args.seeds])
        print(f"{kw}: success {int(np.isfinite(r).sum())}/{r.size}, median {np.median(r):.0f}, "
              f"runs {[int(x) if np.isfinite(x) else 'inf' for x in r]}", flush=True)


if __name__ == "__main__":
    main()
