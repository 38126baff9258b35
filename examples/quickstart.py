"""The dereps pipeline in pieces: demonstrations -> ProMP -> the default search, by hand.

What ``dereps learn --task assembly --backend kinematic`` does, written out with
the library's parts on the fast kinematic backend, with the options that run
uses (``LearnConfig.for_task``: the task's ``[learn]`` and the library's
defaults, the same that ``dereps config --task assembly --backend kinematic``
prints): synthesise demonstrations of the dual-arm assembly, fit one ProMP to
all arms at once (Eqs. 1-6), start the search where conditioning it on the
task's targets puts it, and improve it with the default learner (the
Gauss-Newton search on the task's error vector; ``--method dereps`` is the
paper's REPS with its three mechanisms) through the ask/tell interface, until
the mean meets every threshold of the task.  It says whether it did and exits
with 1 if not.

Usage::

    python examples/quickstart.py [--updates N] [--seed 0] [--method M]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from dereps import GaussianBasis, ProMP
from dereps.learn import LearnConfig
from dereps.search import Gaussian
from dereps.search_space import task_covariance
from dereps.sim.backend import make_backend
from dereps.skill import Skill, condition_on_task, synthesize_demos
from dereps.tasks.reward import check_thresholds
from dereps.tasks.spec import load_task


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=None, help="most updates (default: the run's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", default=None, help="a method of dereps learn (default: the task's)")
    args = parser.parse_args()

    cfg = LearnConfig.for_task("assembly", method=args.method, backend="kinematic",
                               max_updates=args.updates)  # what `dereps learn` would use
    print(f"method {cfg.method}: K = {cfg.rollouts}, eps = {cfg.kl_bound:g}, start {cfg.start}")
    rng = np.random.default_rng(args.seed)  # the only seed: every draw below comes from it
    task = load_task(cfg.task)
    check_thresholds(task)
    demos = synthesize_demos(task, rng)  # 30 demonstrations, (T, 2 arms, 7) poses each
    promp = ProMP.fit_poses(demos, basis=GaussianBasis(cfg.n_basis))  # Eqs. 1-6
    skill = Skill(task, promp, make_backend(cfg.backend, task.rig.build(), task.scene))
    mean = condition_on_task(promp, task).mean if cfg.start == "conditioned" else promp.mean
    cov = cfg.prior_scale**2 * promp.cov  # (D, D)
    if cfg.search_space.active:  # the task-shaped search space (examples/grasp_search_space.py)
        cov = cov + task_covariance(promp, task, cfg.search_space)
    prior = Gaussian(mean, cov)
    search = cfg.make_optimizer(prior, promp.demo_weights, task.reward_supremum)

    def evaluate_mean() -> tuple[float, dict[str, float], bool]:
        ev, _ = skill.evaluate(search.mean[None])
        return float(ev.rewards[0]), {k: float(v[0]) for k, v in ev.metrics.items()}, bool(ev.success[0])

    r, metrics, ok = evaluate_mean()
    search.tell_mean(r)  # Algorithm 1, "Testing": the baseline
    rollouts = 1
    print(f"update   0  reward of the mean {r:9.4f}  grip {metrics['grip_error_m'] * 1e3:5.2f} mm"
          f"  fit {metrics['part_fit_m'] * 1e3:5.2f} mm")
    update = 0
    while not ok and update < cfg.max_updates:
        update += 1
        W = search.ask(rng)  # (K, D) weight samples
        ev, _ = skill.evaluate(W)  # K rollouts on the backend
        if getattr(search, "uses_residuals", False):  # the Gauss-Newton search models the errors
            diag = search.tell(W, ev.rewards, residuals=ev.residuals)  # type: ignore[call-arg]
        else:
            diag = search.tell(W, ev.rewards)  # REPS: Eqs. 22-32
        r, metrics, ok = evaluate_mean()
        accepted = search.tell_mean(r)  # revisiting, Eq. 30 (REPS)
        rollouts += W.shape[0] + 1
        print(f"update {update:3d}  reward of the mean {r:9.4f}  grip {metrics['grip_error_m'] * 1e3:5.2f} mm"
              f"  fit {metrics['part_fit_m'] * 1e3:5.2f} mm  KL {diag.kl:.3f}"
              f"{'' if accepted else '  (rejected)'}")
    for k, limit in task.thresholds.items():
        print(f"  {k:28s} {metrics[k]:10.3e} <= {limit:10.3e}  {'yes' if metrics[k] <= limit else 'NO'}")
    if ok:
        print(f"thresholds met after {update} updates, {rollouts} rollouts")
        return 0
    print(f"thresholds not met within {update} updates, {rollouts} rollouts")
    return 1


if __name__ == "__main__":
    sys.exit(main())
