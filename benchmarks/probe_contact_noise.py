"""How much the parts' fit changes between MuJoCo rollouts a hair apart in weight space.

Runs ``--updates`` updates of the Gauss-Newton search on the MuJoCo assembly
(seed ``--seed``, the task's defaults), then evaluates 20 weight vectors
``mean + s B z`` around the mean for several scales ``s`` (``B``: the searched
directions scaled by their standard deviation, ``z ~ N(0, I)``), and prints
the mean and standard deviation of each thresholded metric, in units of its
threshold.  A spread that does not vanish as ``s -> 0`` is the contacts' doing,
not the weights': where in the slot's play a peg rests.

    python benchmarks/probe_contact_noise.py --updates 5
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from dereps.learn import LearnConfig
from dereps.learn.build import build_skill


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--updates", type=int, default=5)
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    cfg = LearnConfig.for_task("assembly", method="gauss-newton", backend="mujoco", seed=args.seed, threads=1)
    skill, _, _, prior = build_skill(cfg)
    opt = cfg.make_optimizer(prior, None)
    rng = np.random.default_rng(np.random.default_rng(args.seed).integers(2**63))
    for _ in range(args.updates):
        W = opt.ask(rng)
        ev, _ = skill.evaluate(W)
        opt.tell(W, ev.rewards, residuals=ev.residuals)  # type: ignore[call-arg]
    B = opt._basis()  # type: ignore[attr-defined]
    thresholds = skill.task.thresholds
    probe = np.random.default_rng(1)
    print(f"after {args.updates} updates, {B.shape[1]} searched directions; metric / threshold, mean +- std of 20")
    for scale in (0.0, 1e-3, 1e-2, 1e-1):
        Z = probe.standard_normal((20, B.shape[1]))
        ev, _ = skill.evaluate(opt.mean + scale * Z @ B.T)
        cells = " ".join(f"{k} {np.mean(ev.metrics[k]) / v:.2f}+-{np.std(ev.metrics[k]) / v:.2f}"
                         for k, v in thresholds.items())
        print(f"s = {scale:g}: {cells}", flush=True)


if __name__ == "__main__":
    main()
