"""How well a linear model of the weights predicts each error and each object's position.

Runs ``--updates`` updates of the Gauss-Newton search on a MuJoCo task (seed
``--seed``, the task's defaults, ``--weighting`` of the search), then draws
``--rollouts`` mirrored samples around the mean, fits the search's model (the
leading eigen-directions of the covariance, ordinary least squares, the
trimming of ``GaussNewton``) and prints each quantity's leave-one-out
predictive power ``Q^2`` (:func:`dereps.search.gauss_newton.predictive_weights`;
1: linear in the weights, 0: not predicted at all) and its spread over the
samples:

- every component of the task's error vector (``Evaluation.residuals``, as
  the search sees it);
- every object's position at several instants (``--times``), mm.

An object whose position is not predicted before anything touches it (a
floating part pushed by the fingers that approach it) makes every error after
it unpredictable: no search that models the errors can aim there.

    python benchmarks/probe_predictability.py --task space_assembly3 --seed 4 --updates 10
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from dereps.learn import LearnConfig
from dereps.learn.build import build_skill
from dereps.search.gauss_newton import GaussNewton, predictive_weights


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="space_assembly3")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--updates", type=int, default=10)
    ap.add_argument("--rollouts", type=int, default=60)
    ap.add_argument("--times", type=float, nargs="+", default=[1.0, 1.4, 1.6, 2.0, 2.5, 3.0, 3.5])
    ap.add_argument("--weighting", default="none", help="gn_weighting of the search: none or press")
    ap.add_argument("--prior-scale", type=float, default=None,
                    help="LearnConfig.prior_scale (default: the task's)")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    cfg = LearnConfig.for_task(args.task, method="gauss-newton", backend="mujoco", seed=args.seed,
                               threads=1, gn_weighting=args.weighting,
                               **({} if args.prior_scale is None else {"prior_scale": args.prior_scale}))
    skill, _, _, prior = build_skill(cfg)
    opt = GaussNewton(prior, cfg.baseline_config())
    rng = np.random.default_rng(np.random.default_rng(args.seed).integers(2**63))
    for _ in range(args.updates):
        W = opt.ask(rng)
        ev, _ = skill.evaluate(W)
        opt.tell(W, ev.rewards, ev.residuals)
        ev, _ = skill.evaluate(opt.mean[None])
        opt.tell_mean(ev.rewards[0])
    mean_ev, _ = skill.evaluate(opt.mean[None])
    print(f"{args.task}, seed {args.seed}, after {args.updates} updates: mean's metrics",
          {k: round(float(v[0]), 5) for k, v in mean_ev.metrics.items()
           if k in skill.task.thresholds})
    W = opt.ask(rng, args.rollouts)
    ev, ro = skill.evaluate(W)
    E = ev.residuals
    cost = np.sum(E**2, axis=1)
    keep = np.isfinite(cost) & (cost <= opt.config.trim * np.median(cost[np.isfinite(cost)]))
    B = opt._basis()
    Z = np.linalg.lstsq(B, (W[keep] - opt.mean).T, rcond=None)[0].T
    A = np.hstack([np.ones((Z.shape[0], 1)), Z])

    def q2(Y: np.ndarray) -> np.ndarray:
        return predictive_weights(A, Y, np.linalg.lstsq(A, Y, rcond=None)[0])

    np.set_printoptions(precision=2, suppress=True, linewidth=160)
    print(f"{int(keep.sum())} of {args.rollouts} rollouts fitted over {B.shape[1]} directions "
          f"(prior std x {cfg.prior_scale})")
    print("error vector, Q^2:", q2(E[keep]))
    print("error vector, std:", E[keep].std(axis=0))
    for t in args.times:
        g = int(np.searchsorted(ro.time, t))
        for name in ro.object_names:
            P = ro.object_pos[keep, g, ro.object_index(name)] * 1e3
            print(f"t = {ro.time[g]:.2f} s  {name:>8}: Q^2 {q2(P)}, std {P.std(axis=0)} mm")


if __name__ == "__main__":
    main()
