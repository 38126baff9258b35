"""Reaction-aware skill on a free-floating spacecraft: base disturbance with and without the penalty.

For one multi-arm space task (default ``space_assembly3``) on the MuJoCo
backend (free-floating base, zero gravity), learning runs from the same
demonstrations and seed:

``penalty 0``
    the task's reward (Eq. 34 over every arm's grip and dock points);
``penalty W`` (one run per weight of ``--weights``)
    the same reward minus ``W * max_t angle(base(t), base(0))^2``
    (``[reward] base_attitude_weight = W``, 1/rad^2).

It reports, for the demonstrations' mean (update 0 of either run: the LfD
prior's mean) and for the final mean of each run: the base attitude change
(rad) and linear drift (m) over the rollout, the task errors (m) and the
reward.  The task file is the packaged one with only ``base_attitude_weight``
changed (written to a temporary directory and passed by path, as
``dereps learn --task-file`` would).

A full MuJoCo run (K = 100, 300 updates) takes hours on two cores; the
defaults (K = 30, 12 updates, one thread) take a few minutes and show the
direction and size of the effect, not converged numbers.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_reaction.py \\
        [--task space_assembly3] [--weights 2e4,1e5] [--updates 12] [--rollouts 30] \\
        [--seed 0] [--threads 1] [--out reaction.md]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import re  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from importlib import resources  # noqa: E402
from pathlib import Path  # noqa: E402

from dereps.atomic import atomic_write_text  # noqa: E402
from dereps.learn import config_for_method, learn  # noqa: E402

COLUMNS = ("base_attitude_change_rad", "base_drift_m", "grip_error_m", "dock_error_m")


def task_file(task: str, weight: float, folder: Path) -> Path:
    """The packaged task ``task`` with ``[reward] base_attitude_weight = weight``, as a file."""
    text = resources.files("dereps.tasks").joinpath(f"{task}.toml").read_text()
    new, n = re.subn(r"(?m)^base_attitude_weight\s*=\s*[^#\n]*",
                     f"base_attitude_weight = {weight!r}   ", text)
    if n != 1:
        raise SystemExit(f"{task}.toml has no single [reward] base_attitude_weight line")
    path = folder / f"{task}_w{weight:g}.toml"
    atomic_write_text(path, new)
    return path


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="space_assembly3")
    ap.add_argument("--weights", type=lambda v: [float(x) for x in v.split(",") if x],
                    default=[2e4, 1e5], help="base_attitude_weight values (1/rad^2), comma separated; "
                    "a run without the penalty is always made")
    ap.add_argument("--updates", type=int, default=12)
    ap.add_argument("--rollouts", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--method", default="dereps")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)

    rows = []
    demo = None
    with tempfile.TemporaryDirectory() as tmp:
        for weight in [0.0, *args.weights]:
            path = task_file(args.task, weight, Path(tmp))
            cfg = config_for_method(args.method, task=str(path), backend="mujoco", seed=args.seed,
                                    max_updates=args.updates, rollouts=args.rollouts,
                                    threads=args.threads, stop_at_threshold=False)
            t0 = time.perf_counter()
            res = learn(cfg, None, figures=False)
            wall = time.perf_counter() - t0
            hist = dict(zip(res.history_header, zip(*res.history, strict=True), strict=True))
            if demo is None:  # update 0: the demonstrations' mean, same for both runs
                demo = {c: hist[c][0] for c in COLUMNS} | {"reward": hist["mean_reward"][0]}
            rows.append((weight, {c: res.metrics[c] for c in COLUMNS}, res.reward, wall,
                         res.updates))
            print(f"weight {weight:g}: {res.updates} updates, {wall:.0f} s, "
                  + ", ".join(f"{c} {res.metrics[c]:.4g}" for c in COLUMNS), flush=True)
    assert demo is not None

    def fmt(m: dict[str, float]) -> str:
        return (f"{1e3 * m['base_attitude_change_rad']:.2f} | {1e3 * m['base_drift_m']:.2f} | "
                f"{1e3 * m['grip_error_m']:.2f} | {1e3 * m['dock_error_m']:.2f}")

    cmd = ("OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_reaction.py "
           f"--task {args.task} --weights {','.join(f'{w:g}' for w in args.weights)} "
           f"--updates {args.updates} "
           f"--rollouts {args.rollouts} --seed {args.seed} --threads {args.threads} "
           f"--method {args.method}")
    lines = [
        f"Reaction-aware skill, `{args.task}` on MuJoCo (free-floating base, zero gravity), "
        f"{args.method}, K = {args.rollouts}, {args.updates} updates, seed {args.seed}.",
        "",
        "| policy | base attitude change (mrad) | base drift (mm) | grip error (mm) "
        "| dock error (mm) | reward of Eq. 34 | wall (s) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
        f"| demonstrations' mean | {fmt(demo)} | {demo['reward']:.4g} | |",
    ]
    for weight, m, reward, wall, _ in rows:
        # the penalised run's reward includes the penalty; report the task part
        task_reward = reward + weight * m["base_attitude_change_rad"] ** 2
        label = "learned, no penalty" if weight == 0 else f"learned, base_attitude_weight = {weight:g}"
        lines.append(f"| {label} | {fmt(m)} | {task_reward:.4g} | {wall:.0f} |")
    lines += ["", f"Command: `{cmd}`", ""]
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        atomic_write_text(args.out, text)
    return text


if __name__ == "__main__":
    main()
