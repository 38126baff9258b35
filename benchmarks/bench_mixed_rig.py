"""Speed of the kinematic batch on a mixed rig (a Panda and a UR5e) against two Pandas.

The assembly of ``assembly`` (two Pandas) and of ``assembly_ur5e`` (arm 1 a
UR5e, ``dereps.robots.arms.builtin_arm("ur5e")``): for each, the run's skill
as ``dereps learn --backend kinematic`` builds it (synthetic demonstrations,
ProMP, prior; ``dereps.learn.build.build_skill``, seed ``--seed``), ``-K``
weight vectors drawn from the prior, and the median over ``--repeats`` runs of
``skill.rollout(W)``: the command, the kinematic backend's ``execute`` (IK,
joint tracking, FK, objects, limit usage) and nothing else; with its IK and
tracking stages (``info["ik_time_s"]``, ``info["track_time_s"]``), the IK of
each arm alone (a rig of that arm, its targets only) and the batch with the
task's reward and metrics (``skill.evaluate``).  The two rigs' runs are
interleaved (a load on the machine hits both alike); printed are the median
and, in parentheses, the minimum, ms.  The IK runs compiled (numba) unless
``DEREPS_NUMBA=0``: the Panda's ``dereps.robots._panda_numba``, an arm from a model
``ArmModel.ik``'s ``dereps.robots._chain_numba``.

Single-threaded (BLAS/OpenMP threads pinned to 1 before numpy is imported).

Usage::

    .venv/bin/python benchmarks/bench_mixed_rig.py [-K 40] [--repeats 15] [--seed 100]
    DEREPS_NUMBA=0 .venv/bin/python benchmarks/bench_mixed_rig.py   # numpy only
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from dereps.compiled import numba_enabled  # noqa: E402
from dereps.learn import LearnConfig  # noqa: E402
from dereps.learn.build import build_skill  # noqa: E402

TASKS = ("assembly", "assembly_ur5e")


def timed(fn: Any) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


class Case:
    """One task's skill, its batch and the calls that are timed."""

    def __init__(self, task: str, K: int, seed: int) -> None:
        skill, _, _, prior = build_skill(LearnConfig(task=task, backend="kinematic", seed=seed))
        self.task, self.skill = task, skill
        self.W = np.asarray(prior.sample(np.random.default_rng(seed), K))
        self.rig = skill.backend.rig
        cmd = skill.command(self.W)
        self.G = cmd.pos.shape[1]
        # one arm's IK alone: a rig of that arm, its targets only
        self.alone = []
        for a, arm in enumerate(self.rig.arms):
            sub = type(self.rig)(arms=(arm,), base_pos=self.rig.base_pos,
                                 base_quat=self.rig.base_quat, limits=self.rig.limits)
            self.alone.append((arm.model_name, lambda sub=sub, a=a, cmd=cmd: sub.ik_trajectory(
                cmd.pos[:, :, a:a + 1], cmd.quat[:, :, a:a + 1])))
        self.times: dict[str, list[float]] = {"rollout": [], "ik": [], "track": [], "evaluate": []}
        self.times.update({f"alone{a}": [] for a in range(self.rig.n_arms)})
        self.failed = 0

    def run_once(self) -> None:
        t0 = time.perf_counter()
        ro = self.skill.rollout(self.W)
        self.times["rollout"].append(time.perf_counter() - t0)
        self.times["ik"].append(ro.info["ik_time_s"])
        self.times["track"].append(ro.info["track_time_s"])
        self.failed = int(np.sum(ro.failed))
        self.times["evaluate"].append(timed(lambda: self.skill.evaluate(self.W)))
        for a, (_, fn) in enumerate(self.alone):
            self.times[f"alone{a}"].append(timed(fn))

    def ms(self, key: str) -> str:
        x = 1e3 * np.asarray(self.times[key])
        return f"{np.median(x):.1f} ({np.min(x):.1f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-K", type=int, default=40, help="rollouts per batch (the assembly's default)")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--seed", type=int, default=100)
    args = ap.parse_args()
    cases = [Case(t, args.K, args.seed) for t in TASKS]
    for c in cases:  # warm-up: compiles numba kernels on a first run
        c.run_once()
        for v in c.times.values():
            v.clear()
    for _ in range(args.repeats):  # interleaved, so that a load on the machine hits both alike
        for c in cases:
            c.run_once()
    print(f"kinematic batch, K = {args.K}, {args.repeats} runs of each rig interleaved, one "
          f"thread, {'compiled (numba)' if numba_enabled() else 'numpy only (DEREPS_NUMBA=0)'} "
          "IK; ms, median (min)")
    print("| task | arms | G | batch (skill.rollout) | IK | tracking | IK per arm alone | "
          "rollout + reward (skill.evaluate) | failed |")
    print("|---|---|---|---|---|---|---|---|---|")
    for c in cases:
        per = ", ".join(f"{name} {c.ms(f'alone{a}')}" for a, (name, _) in enumerate(c.alone))
        print(f"| `{c.task}` | {' + '.join(c.rig.model_names)} | {c.G} | {c.ms('rollout')} | "
              f"{c.ms('ik')} | {c.ms('track')} | {per} | {c.ms('evaluate')} | {c.failed} |")
    base, mixed = cases

    def ratio(key: str) -> str:
        b, m = np.asarray(base.times[key]), np.asarray(mixed.times[key])
        return f"x{np.median(m) / np.median(b):.2f} (min x{np.min(m) / np.min(b):.2f})"

    print(f"mixed rig / all-Panda rig: batch {ratio('rollout')}, IK {ratio('ik')}")


if __name__ == "__main__":
    main()
