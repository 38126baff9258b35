"""The grasp in the task-shaped search space, by hand: ProMP -> search space -> Gauss-Newton.

What ``dereps learn --task grasp --backend kinematic`` does, written out with
the library's parts and that run's options (``LearnConfig.for_task``: the
grasp file's ``[learn.gauss-newton]`` and ``[learn.gauss-newton.kinematic]``
tables; ``dereps config --task grasp --backend kinematic`` prints them): fit
one ProMP to the demonstrations of both arms, add prior variance around the
task's key instants (:mod:`dereps.search_space`: the grasp instant and every
``search_spacing`` s of the board's transport), and search it with the
Gauss-Newton search on the rollouts' error vectors
(:mod:`dereps.search.gauss_newton`), sampling only the searched directions.
``--no-space`` searches the demonstrations' subspace alone, where the board's
tilt stays above its threshold.  It says whether the mean met every threshold
of the task and exits with 1 if not.

Usage::

    python examples/grasp_search_space.py [--updates N] [--seed 0] [--no-space]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from dereps import GaussianBasis, ProMP
from dereps.learn import LearnConfig
from dereps.search import Gaussian, GaussNewton
from dereps.search_space import key_instants, task_covariance
from dereps.sim.backend import make_backend
from dereps.skill import Skill, condition_on_task, synthesize_demos
from dereps.tasks.spec import load_task


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=None, help="most updates (default: the run's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-space", action="store_true", help="the demonstrations' subspace only")
    args = parser.parse_args()

    space_off = {"search_pos_std": 0.0, "search_rot_std": 0.0} if args.no_space else {}
    cfg = LearnConfig.for_task("grasp", backend="kinematic", max_updates=args.updates, **space_off)
    print(f"method {cfg.method}: K = {cfg.rollouts}, eps = {cfg.kl_bound:g}, {cfg.gn_reuse} batches "
          f"reused, sampling {cfg.gn_sampling}, search space {cfg.search_pos_std:g} m, "
          f"{cfg.search_rot_std:g} rad")
    rng = np.random.default_rng(args.seed)  # the only seed: every draw below comes from it
    task = load_task(cfg.task)
    demos = synthesize_demos(task, rng)
    promp = ProMP.fit_poses(demos, basis=GaussianBasis(cfg.n_basis))  # Eqs. 1-6
    skill = Skill(task, promp, make_backend(cfg.backend, task.rig.build(), task.scene))

    space = cfg.search_space
    print("key instants (s):", ", ".join(f"{t:.2f}" for t in key_instants(task, space.spacing)))
    cov = cfg.prior_scale**2 * promp.cov  # (D, D)
    if space.active:
        cov = cov + task_covariance(promp, task, space)
    mean = condition_on_task(promp, task).mean if cfg.start == "conditioned" else promp.mean
    search = GaussNewton(Gaussian(mean, cov), cfg.baseline_config())  # the run's GaussNewtonConfig
    rollouts = 0
    update = 0
    for update in range(1, cfg.max_updates + 1):
        W = search.ask(rng)                          # (K, D) weight samples
        ev, _ = skill.evaluate(W)                    # K rollouts: rewards, metrics, error vectors
        search.tell(W, ev.rewards, ev.residuals)     # a linear model of the errors, a KL-bounded step
        mean_ev, _ = skill.evaluate(search.mean[None])
        search.tell_mean(float(mean_ev.rewards[0]))
        rollouts += W.shape[0] + 1
        m = {k: float(v[0]) for k, v in mean_ev.metrics.items()}
        print(f"update {update:3d}  rollouts {rollouts:5d}  tilt {m['attitude_max_rad'] * 1e3:5.2f} mrad"
              f"  grasp {m['grasp_error_m'] * 1e3:5.2f} mm  goal {m['goal_error_m'] * 1e3:5.2f} mm"
              f"  slip {m['grip_slip_m'] * 1e3:4.2f} mm")
        if bool(mean_ev.success[0]):
            break
    for k, limit in task.thresholds.items():
        print(f"  {k:28s} {m[k]:10.3e} <= {limit:10.3e}  {'yes' if m[k] <= limit else 'NO'}")
    if bool(mean_ev.success[0]):
        print(f"thresholds met after {update} updates, {rollouts} rollouts")
        return 0
    print(f"thresholds not met within {update} updates, {rollouts} rollouts")
    return 1


if __name__ == "__main__":
    sys.exit(main())
