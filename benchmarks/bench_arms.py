"""Learning efficiency and cost per update vs the number of arms (2, 3, 4 Pandas).

Tasks, one per arm count (all ``kind = "assembly"``: each task file's reward
and success criteria, the grippers at their grip and docking points and the
parts mated, or the captured panel at its berthing pose; see
``docs/results/criteria.md``):

====  ===================  ==============================================
arms  task                 what the arms do
====  ===================  ==============================================
2     ``assembly``         the paper's dual-arm assembly (fixed bench)
3     ``space_assembly3``  two hold a floating panel, one inserts a part
4     ``space_capture4``   four capture a panel and carry it to a berth
====  ===================  ==============================================

Part 1 (learning efficiency): every method (default ``dereps``, ``reps``,
``cmaes``; ``promp-condition``, the LfD-only baseline, is run once per seed)
x seed on the kinematic backend (it treats the spacecraft as fixed), with
the settings ``dereps learn`` uses for that task and method (the task file's
``[learn]``; ``--rollouts`` overrides K), stopping at the threshold.  Reported per (arms,
method): successes, median and IQR of rollouts to threshold and of updates
to threshold (a run that never reaches it counts as ``max_updates``, as in
the paper), median wall time per run.

Part 2 (cost per update vs the weight dimension D = arms x 7 pose DoFs x
N basis): median wall time of one REPS update (ask K samples, execute them on
the kinematic backend, evaluate, tell, test the mean), split into execution
(IK + tracking + reward) and search (sampling and the REPS update, Eqs.
22-29), over ``--timing-updates`` updates.  ``--mujoco-rollouts K`` adds the
time to execute K samples on the MuJoCo backend (floating base where the
task has one; one thread).

Everything runs in this one process, one run after the other, with one
BLAS thread.  Prints a markdown table and writes it to ``--out``.

Usage::

    .venv/bin/python benchmarks/bench_arms.py --out arms.md \\
        [--seeds 3] [--max-updates 150] [--rollouts K] [--methods gauss-newton,dereps,reps,cmaes]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from dereps.atomic import atomic_write_text  # noqa: E402
from dereps.learn import LearnConfig, build_skill, config_for_method, learn  # noqa: E402
from dereps.skill import condition_on_task  # noqa: E402

TASKS = {2: "assembly", 3: "space_assembly3", 4: "space_capture4"}


def efficiency(arms: int, method: str, seeds: int, max_updates: int, K: int | None) -> dict:
    """Runs of ``method`` on the task with ``arms`` arms; summary statistics."""
    task = TASKS[arms]
    upd, rol, walls, ok = [], [], [], 0
    for seed in range(seeds):
        t0 = time.perf_counter()
        if method == "promp-condition":
            skill, promp, _, _ = build_skill(LearnConfig(task=task, backend="kinematic", seed=seed))
            ev, _ = skill.evaluate(condition_on_task(promp, skill.task).mean[None])
            success, u, r = bool(ev.success[0]), 0, 1
            extra = ev.sample(0)
        else:
            cfg = LearnConfig.for_task(task, method=method, backend="kinematic", seed=seed,
                                       max_updates=max_updates, **({} if K is None else {"rollouts": K}))
            res = learn(cfg, None, figures=False)
            success = res.updates_to_threshold is not None
            u = res.updates_to_threshold if success else max_updates
            r = res.rollouts  # all rollouts performed (up to max_updates if it failed)
            extra = res.metrics
        walls.append(time.perf_counter() - t0)
        ok += success
        upd.append(u)
        rol.append(r)
        print(f"  {arms} arms {method:16s} seed {seed}: success {success}, updates {u}, "
              f"rollouts {r}, grip {1e3 * extra['grip_error_m']:.2f} mm, "
              f"dock {1e3 * extra['dock_error_m']:.2f} mm, {walls[-1]:.1f} s", flush=True)
    return {"arms": arms, "task": task, "method": method, "seeds": seeds, "success": ok,
            "updates": upd, "rollouts": rol, "wall": walls,
            "K": None if method == "promp-condition" else cfg.rollouts}


def update_cost(arms: int, K: int, n_updates: int, mujoco_K: int) -> dict:
    """Median wall time of one REPS update on the kinematic backend, split in parts."""
    task = TASKS[arms]
    cfg = config_for_method("reps", task=task, backend="kinematic", seed=0, rollouts=K)
    skill, promp, _, prior = build_skill(cfg)
    search = cfg.make_optimizer(prior, promp.demo_weights)
    rng = np.random.default_rng(0)
    ev, _ = skill.evaluate(search.mean[None])
    search.tell_mean(float(ev.rewards[0]))
    t_exec, t_search, t_total = [], [], []
    for _ in range(n_updates):
        t0 = time.perf_counter()
        W = search.ask(rng)
        t1 = time.perf_counter()
        ev, _ = skill.evaluate(W)
        t2 = time.perf_counter()
        search.tell(W, ev.rewards)
        t3 = time.perf_counter()
        ev_m, _ = skill.evaluate(search.mean[None])
        search.tell_mean(float(ev_m.rewards[0]))
        t4 = time.perf_counter()
        t_exec.append((t2 - t1) + (t4 - t3))
        t_search.append((t1 - t0) + (t3 - t2))
        t_total.append(t4 - t0)
    out = {"arms": arms, "D": int(promp.dim), "dofs": promp.layout.n_dofs,
           "total": float(np.median(t_total)),
           "exec": float(np.median(t_exec)), "search": float(np.median(t_search)), "mujoco": None}
    if mujoco_K:
        mcfg = LearnConfig(task=task, backend="mujoco", seed=0, threads=1)
        mskill, mpromp, _, _ = build_skill(mcfg)
        W = np.random.default_rng(0).multivariate_normal(mpromp.mean, mpromp.cov, size=mujoco_K,
                                                         method="cholesky")
        mskill.evaluate(W[:1])  # warm-up
        t0 = time.perf_counter()
        mskill.evaluate(W)
        out["mujoco"] = time.perf_counter() - t0
        out["mujoco_K"] = mujoco_K
    print(f"  {arms} arms D = {out['D']}: update {out['total']:.3f} s "
          f"(execution {out['exec']:.3f} s, search {out['search']:.3f} s)"
          + (f", MuJoCo {mujoco_K} samples {out['mujoco']:.1f} s" if mujoco_K else ""), flush=True)
    return out


def _med(v: list[float]) -> str:
    """Median (IQR)."""
    q1, q2, q3 = np.percentile(v, [25, 50, 75])
    return f"{q2:.0f} ({q1:.0f}-{q3:.0f})"


def table(eff: list[dict], cost: list[dict], args: argparse.Namespace, wall: float) -> str:
    cmd = (f".venv/bin/python benchmarks/bench_arms.py --seeds {args.seeds} "
           f"--max-updates {args.max_updates} "
           + (f"--rollouts {args.rollouts} " if args.rollouts else "") +
           f"--methods {','.join(args.methods)} --timing-updates {args.timing_updates}"
           + (f" --mujoco-rollouts {args.mujoco_rollouts}" if args.mujoco_rollouts else "")
           + (f" --arms {','.join(map(str, args.arms))}" if args.arms != sorted(TASKS) else "")
           + " --out FILE")
    lines = [
        f"Learning efficiency vs number of arms: kinematic backend (base fixed), each "
        f"method with the task's defaults (K per update in the table), at most "
        f"{args.max_updates} updates, seeds 0-{args.seeds - 1}; rollouts and updates to the "
        "task file's thresholds (docs/results/criteria.md) as median (IQR), a failed run "
        "counted with the rollouts it performed and max_updates.",
        "",
        "| arms | task | D | method | K | success | rollouts to threshold | updates to threshold "
        "| wall per run (s) |",
        "| ---: | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    dims = {c["arms"]: c["D"] for c in cost}
    for e in eff:
        D = dims.get(e["arms"], 7 * e["arms"] * 30)
        if e["method"] == "promp-condition":  # one rollout, no updates: success or not
            upd = rol = "n/a (LfD only, 1 rollout)"
        else:
            upd, rol = _med(e["updates"]), _med(e["rollouts"])
        lines.append(
            f"| {e['arms']} | `{e['task']}` | {D} | {e['method']} | {e['K'] or '-'} | "
            f"{e['success']}/{e['seeds']} | {rol} | {upd} | {np.median(e['wall']):.1f} |"
        )
    lines += [
        "",
        f"Wall time per REPS update vs weight dimension D (K = {args.rollouts or 100}, one core, "
        f"median of {args.timing_updates} updates; execution = IK, tracking and reward of the "
        "K samples and the mean; search = sampling and the REPS update):",
        "",
        "| arms | pose DoFs | D | update (s) | execution (s) | search (s) |"
        + (" MuJoCo, K samples (s) |" if args.mujoco_rollouts else ""),
        "| ---: | ---: | ---: | ---: | ---: | ---: |" + (" ---: |" if args.mujoco_rollouts else ""),
    ]
    for c in cost:
        row = (f"| {c['arms']} | {c['dofs']} | {c['D']} | {c['total']:.3f} | {c['exec']:.3f} | "
               f"{c['search']:.3f} |")
        if args.mujoco_rollouts:
            row += f" {c['mujoco']:.1f} (K = {c['mujoco_K']}) |"
        lines.append(row)
    lines += ["", f"Command: `{cmd}` ({wall / 60:.1f} min on {platform.machine()}, "
              "one process, one thread).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="markdown file to write")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--max-updates", type=int, default=150)
    ap.add_argument("--rollouts", type=int, default=None, help="K of every method (default: each its own)")
    ap.add_argument("--methods", type=lambda s: [m for m in s.split(",") if m],
                    default=["gauss-newton", "dereps", "reps", "cmaes", "promp-condition"])
    ap.add_argument("--arms", type=lambda s: [int(a) for a in s.split(",")], default=[2, 3, 4])
    ap.add_argument("--timing-updates", type=int, default=5)
    ap.add_argument("--mujoco-rollouts", type=int, default=0)
    args = ap.parse_args(argv)
    for a in args.arms:
        if a not in TASKS:
            raise SystemExit(f"--arms: {a} is not one of {sorted(TASKS)}")
    t0 = time.perf_counter()
    print("wall time per update vs D", flush=True)
    cost = [update_cost(a, args.rollouts or 100, args.timing_updates, args.mujoco_rollouts)
            for a in args.arms]
    print("learning efficiency", flush=True)
    eff = [efficiency(a, m, args.seeds, args.max_updates, args.rollouts)
           for a in args.arms for m in args.methods]
    text = table(eff, cost, args, time.perf_counter() - t0)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, text)
    return text


if __name__ == "__main__":
    main()
