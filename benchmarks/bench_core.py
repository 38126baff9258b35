"""Micro-benchmark of the numerical core: one REPS update and one ProMP fit.

Times (median of ``--repeats`` runs after ``--warmup`` runs, one BLAS thread):

* one REPS update with K = 100 -- ``ask`` + rewards + ``tell`` + ``tell_mean``
  -- at D = 420 (2 arms x 7 pose DoFs x 30 basis functions) and D = 840
  (4 arms), with the standard configuration and with all three mechanisms
  (``REPSConfig.dereps()``).  The prior is a ProMP fitted to 30 synthetic
  pose demonstrations; the reward is a cheap quadratic in 10 linear
  combinations of the weights (a few microseconds, so the figure is the
  optimiser's own cost, not a simulator's);
* one CMA-ES update (``ask`` + ``tell`` + ``tell_mean``, K = 100) at the same
  dimensions with the separable (``diagonal``, the default) and the full
  covariance model, on the same prior and reward;
* the replay of a CMA-ES checkpoint (``set_state`` after ``REPLAY`` updates),
  per recorded update;
* ``ProMP.fit`` on 30 demonstrations of 14 DoFs x 200 steps.

Run from the repository root::

    .venv/bin/python benchmarks/bench_core.py [--repeats 50] [--warmup 5]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy is imported

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from dereps.demos.demonstration import Demonstration  # noqa: E402
from dereps.layout import poses_to_dofs  # noqa: E402
from dereps.promp import ProMP  # noqa: E402
from dereps.rotations import quat_from_axis_angle  # noqa: E402
from dereps.search import CMAES, REPS, CMAESConfig, Gaussian, Optimizer, REPSConfig  # noqa: E402

N_DEMOS, N_STEPS, K = 30, 200, 100
REPLAY = 30  # CMA-ES updates replayed by the checkpoint benchmark


def pose_demos(n_arms: int, rng: np.random.Generator) -> list[Demonstration]:
    """``N_DEMOS`` smooth synthetic pose demonstrations of ``n_arms`` arms, ``N_STEPS`` steps."""
    demos = []
    z = np.linspace(0.0, 1.0, N_STEPS)
    for _ in range(N_DEMOS):
        t = z * rng.uniform(2.0, 4.0)
        poses = np.zeros((N_STEPS, n_arms, 7))
        for a in range(n_arms):
            start, end = rng.normal(0, 0.2, 3), rng.normal(0.5, 0.2, 3)
            bump = rng.normal(0, 0.03, 3)
            poses[:, a, :3] = start + np.outer(z, end - start) + np.outer(np.sin(np.pi * z), bump)
            ang = rng.normal(0.8, 0.1) * z
            poses[:, a, 3:] = quat_from_axis_angle(rng.normal(0, 1, 3), ang)
        demos.append(Demonstration.from_arrays(t, poses))
    return demos


def median_ms(fn: Callable[[], object], repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _problem(n_arms: int) -> tuple[ProMP, Callable[[np.ndarray], np.ndarray]]:
    """The prior (a ProMP of synthetic demonstrations) and a cheap quadratic reward."""
    rng = np.random.default_rng(0)
    promp = ProMP.fit_poses(pose_demos(n_arms, rng))
    U, _ = np.linalg.qr(rng.standard_normal((promp.dim, 10)))
    target = U.T @ promp.mean + 0.01

    def reward(w: np.ndarray) -> np.ndarray:
        return -np.sum((w @ U - target) ** 2, axis=-1)

    return promp, reward


def bench_update(n_arms: int, mechanisms: bool, repeats: int, warmup: int) -> tuple[int, float]:
    promp, reward = _problem(n_arms)
    cfg = REPSConfig.dereps() if mechanisms else REPSConfig(kl_bound=0.5, n_rollouts=K)
    search = REPS(Gaussian(promp.mean, promp.cov), cfg, promp.demo_weights)
    return promp.dim, update_ms(search, reward, repeats, warmup)


def update_ms(search: Optimizer, reward: Callable[[np.ndarray], np.ndarray], repeats: int,
              warmup: int) -> float:
    """Median ms of one ``ask`` + ``tell`` + ``tell_mean`` of ``search``."""
    search.tell_mean(float(reward(search.mean)))
    srng = np.random.default_rng(1)

    def update() -> None:
        W = search.ask(srng)
        search.tell(W, reward(W))
        search.tell_mean(float(reward(search.mean)))

    return median_ms(update, repeats, warmup)


def bench_cmaes(n_arms: int, diagonal: bool, repeats: int, warmup: int) -> tuple[int, float, float]:
    """Median ms of one CMA-ES update, and ms per update of replaying a checkpoint."""
    promp, reward = _problem(n_arms)
    prior = Gaussian(promp.mean, promp.cov)
    cfg = CMAESConfig(n_rollouts=K, diagonal=diagonal)
    ms = update_ms(CMAES(prior, cfg), reward, repeats, warmup)
    srng = np.random.default_rng(1)
    rec = CMAES(prior, cfg)
    for _ in range(REPLAY):
        W = rec.ask(srng)
        rec.tell(W, reward(W))
    state = rec.get_state()
    t0 = time.perf_counter()
    CMAES(prior, cfg).set_state(state)
    return promp.dim, ms, 1e3 * (time.perf_counter() - t0) / REPLAY


def bench_fit(repeats: int, warmup: int) -> tuple[int, float]:
    demos = pose_demos(2, np.random.default_rng(2))
    ref = demos[0].poses[0, :, 3:]
    trajs = [(d.time, poses_to_dofs(d.poses, ref)) for d in demos]  # 30 x (200, 14)
    assert trajs[0][1].shape == (N_STEPS, 14)
    D = 14 * 30
    return D, median_ms(lambda: ProMP.fit(trajs), repeats, warmup)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=5)
    args = ap.parse_args(argv)
    if args.repeats < 30:
        ap.error("--repeats must be >= 30")
    rows = []
    for arms in (2, 4):
        for mech in (False, True):
            D, ms = bench_update(arms, mech, args.repeats, args.warmup)
            what = f"REPS update K={K} ({'all mechanisms' if mech else 'standard'}, {arms} arms)"
            rows.append((what, D, ms))
    for arms in (2, 4):
        for diagonal in (True, False):
            D, ms, replay = bench_cmaes(arms, diagonal, args.repeats, args.warmup)
            model = "diagonal" if diagonal else "full"
            rows.append((f"CMA-ES update K={K} ({model}, {arms} arms)", D, ms))
            rows.append((f"CMA-ES checkpoint replay, per update ({model}, {arms} arms)", D, replay))
    D, ms = bench_fit(args.repeats, args.warmup)
    rows.append((f"ProMP.fit {N_DEMOS} demos x 14 DoFs x {N_STEPS} steps", D, ms))
    print(f"command: {' '.join([os.path.relpath(sys.executable), *sys.argv])}")
    print(f"numpy {np.__version__}, python {platform.python_version()}, "
          f"{platform.machine()}, OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}, "
          f"median of {args.repeats} after {args.warmup} warm-up runs\n")
    print("| what | D | median ms |")
    print("| --- | ---: | ---: |")
    for what, D, ms in rows:
        print(f"| {what} | {D} | {ms:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
