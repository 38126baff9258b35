"""Speed of the kinematic backend: one ``execute`` of K=100 samples, G=100 steps, 2 arms.

Single-threaded (BLAS/OpenMP threads pinned to 1 before numpy is imported).
The command is a smooth random pose trajectory within ~10 cm / 0.3 rad of
the dual-Panda home poses (4 s, as the assembly task).  Prints the median of
``--repeats`` runs of the whole ``execute``, of its IK and tracking stages
(``info["ik_time_s"]``, ``info["track_time_s"]``) and of the IK alone, and
whether the compiled (numba) or the numpy path ran (``DEREPS_NUMBA=0``
selects numpy).

Usage::

    .venv/bin/python benchmarks/bench_kinematic.py [--repeats 15] [-K 100] [-G 100]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from dereps.robots import Rig, panda  # noqa: E402
from dereps.rotations import quat_exp, quat_multiply  # noqa: E402
from dereps.sim.kinematic import KinematicBackend  # noqa: E402
from dereps.sim.rollout import PoseCommand  # noqa: E402
from dereps.sim.scene import BoxObject, Grasp, Scene  # noqa: E402


def make_command(rig: Rig, K: int, G: int, rng: np.random.Generator) -> PoseCommand:
    """Smooth random TCP trajectories starting at the home poses, (K, G, A, 3|4)."""
    t = np.linspace(0.0, 4.0, G)
    p0, q0 = rig.initial_tcp()
    A = rig.n_arms
    ph = rng.uniform(0, 2 * np.pi, (K, 1, A, 6))
    w = 2 * np.pi * rng.uniform(0.15, 0.4, (K, 1, A, 6))
    amp = np.concatenate([np.full(3, 0.05), np.full(3, 0.15)])
    s = amp * (np.sin(w * t[None, :, None, None] + ph) - np.sin(ph))
    return PoseCommand(t, p0 + s[..., :3], quat_multiply(quat_exp(s[..., 3:]), q0))


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-K", type=int, default=100)
    ap.add_argument("-G", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    rig = Rig.dual_panda()
    p0, _ = rig.initial_tcp()
    scene = Scene(
        objects=(
            BoxObject(
                "box",
                p0[0].copy(),
                np.array([1.0, 0, 0, 0]),
                ((np.zeros(3), np.full(3, 0.02)),),
                mass=0.1,
            ),
        ),
        grasps=(Grasp(0, "box", 1.5, np.zeros(3), 0.05),),
    )
    backend = KinematicBackend(rig, scene)
    cmd = make_command(rig, args.K, args.G, np.random.default_rng(0))
    K, G, A = cmd.pos.shape[:3]

    stages: list[tuple[float, float]] = []

    def run() -> None:
        ro = backend.execute(cmd)
        stages.append((ro.info["ik_time_s"], ro.info["track_time_s"]))

    t_exec = median_ms(run, args.repeats)
    t_stage_ik, t_track = (1e3 * float(x) for x in np.median(stages[1:], axis=0))
    t_ik = median_ms(lambda: rig.ik_trajectory(cmd.pos, cmd.quat), args.repeats)
    ro = backend.execute(cmd)
    fast = getattr(panda, "_fast_ik", lambda: None)() is not None
    print(
        f"kinematic backend ({'compiled, numba' if fast else 'numpy'}): K={K} G={G} A={A}: "
        f"{t_exec:.1f} ms/batch ({1e3 * K / t_exec:.0f} rollouts/s); medians of "
        f"{args.repeats}: ik {t_stage_ik:.1f} ms, tracking {t_track:.1f} ms"
    )
    print(
        f"  IK alone:        K={K} G={G} A={A}: {t_ik:.1f} ms/batch "
        f"({1e3 * K * G * A / t_ik:.0f} poses/s)"
    )
    print(
        f"  last run: ik {1e3 * ro.info['ik_time_s']:.1f} ms, tracking "
        f"{1e3 * ro.info['track_time_s']:.1f} ms, wall {1e3 * ro.info['wall_time_s']:.1f} ms; "
        f"IK failures {int(ro.failed.sum())}/{K}, max IK residual {ro.ik_error.max():.2e} m, "
        f"max TCP tracking error "
        f"{np.max(np.linalg.norm(ro.ee_pos - cmd.pos, axis=-1)) * 1e3:.1f} mm"
    )


if __name__ == "__main__":
    main()
