"""The grasp in the task-shaped search space, by hand: ProMP -> search space -> Gauss-Newton.

What ``dereps learn --task grasp`` does, written out with the library's parts,
on the fast kinematic backend: fit one ProMP to the demonstrations of both
arms, add prior variance around the task's key instants
(:mod:`dereps.search_space`: the grasp instant and every 0.5 s of the board's
transport), and search it with the Gauss-Newton search on the rollouts' error
vectors (:mod:`dereps.search.gauss_newton`), sampling only the searched
directions.  ``--no-space`` searches the demonstrations' subspace alone, where
the board's tilt stays above its threshold.

Usage::

    python examples/grasp_search_space.py --updates 30 --seed 0 [--no-space]
"""

from __future__ import annotations

import argparse

import numpy as np

from dereps import GaussianBasis, ProMP
from dereps.search import Gaussian, GaussNewton, GaussNewtonConfig
from dereps.search_space import SearchSpace, key_instants, task_covariance
from dereps.sim.backend import make_backend
from dereps.skill import Skill, synthesize_demos
from dereps.tasks.spec import load_task


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=30, help="most updates (>= 1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-space", action="store_true", help="the demonstrations' subspace only")
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)  # the only seed: every draw below comes from it
    task = load_task("grasp")
    demos = synthesize_demos(task, rng)
    promp = ProMP.fit_poses(demos, basis=GaussianBasis(30))  # Eqs. 1-6
    skill = Skill(task, promp, make_backend("kinematic", task.rig.build(), task.scene))

    space = SearchSpace(pos_std=0.0 if args.no_space else 2e-3, rot_std=0.0 if args.no_space else 5e-3)
    print("key instants (s):", ", ".join(f"{t:.2f}" for t in key_instants(task, space.spacing)))
    prior = Gaussian(promp.mean, promp.cov + task_covariance(promp, task, space))  # (D,), (D, D)
    search = GaussNewton(prior, GaussNewtonConfig(kl_bound=12.0, n_rollouts=60, reuse=2, cov_rate=0.2,
                                                  sampling="subspace"))
    rollouts = 0
    for update in range(1, args.updates + 1):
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
            print(f"thresholds met after {rollouts} rollouts")
            return
    print(f"thresholds not met within {rollouts} rollouts")


if __name__ == "__main__":
    main()
