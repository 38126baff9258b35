"""The worker's entry point: one (method, seed) run, its record as plain JSON.

:func:`run_one` is what a local worker process or a Ray task executes
(:mod:`dereps.bench.executors`); it is pure (same spec, same numbers) and
returns a JSON-serialisable record.
"""

from __future__ import annotations

import json
import os
import signal
import time as _time
import warnings
from typing import Any

import numpy as np

from dereps.bench.store import strict_json
from dereps.errors import ConfigError, DerepsWarning, UnknownNameError
from dereps.learn import LearnConfig, learn

__all__ = ["FAULT_MODES", "run_one"]


#: What :func:`run_one` can be told to do in place of its run (its ``fault``): ``raise``
#: raises, ``exit`` ends the worker process (``os._exit(3)``), ``kill`` sends it SIGKILL.
FAULT_MODES = ("raise", "exit", "kill")


def run_one(spec: dict[str, Any], fault: str | None = None) -> dict[str, Any]:
    """Run one (method, seed) and return its record (JSON-serialisable).

    The record is a ``summary.json``-like dict plus ``history`` (header and
    rows of ``history.csv``) and ``trajectory`` (the final mean's commanded
    TCP positions, (G, A, 3) m).  Pure: same spec, same numbers.

    ``fault`` is a testing seam, never set by the library: one of
    :data:`FAULT_MODES`, the failure this attempt simulates before it runs
    anything, so that the fault-tolerance tests (docs/reliability.md) can
    make a worker raise or die, in a local worker process or a Ray worker
    alike (it travels with the job, next to the spec and not in it: the
    spec is the run's identity in its record).  The tests choose it in the
    benchmark's process through :func:`dereps.bench.runner.planned_fault`.
    """
    t0 = _time.perf_counter()
    method = spec["method"]
    if fault is not None:
        _simulate_fault(fault, method, int(spec["seed"]))
    common = dict(task=spec["task"], backend=spec["backend"], seed=int(spec["seed"]),
                  max_updates=int(spec["max_updates"]), rollouts=int(spec["rollouts"]),
                  kl_bound=float(spec["kl_bound"]), threads=int(spec.get("threads") or 1),
                  demos=spec.get("demos"))
    if method == "dapg":
        rec = _run_dapg(common)
    else:
        with warnings.catch_warnings():  # kept in the record (warnings), not printed per worker
            warnings.simplefilter("ignore", DerepsWarning)
            cfg = LearnConfig.for_task(method=method, **common, **dict(spec.get("options") or {}))
            res = learn(cfg, None, figures=False)
        rec = res.to_json()
        rec["history"] = {"header": list(res.history_header), "rows": [list(r) for r in res.history]}
        rec["trajectory"] = np.asarray(res.trajectory).tolist()
        rec["initial_trajectory"] = np.asarray(res.initial_trajectory).tolist()
    rec["method"] = method
    rec["wall_s"] = _time.perf_counter() - t0
    return strict_json(json.loads(json.dumps(rec, default=_jsonable)))


def _simulate_fault(fault: str, method: str, seed: int) -> None:
    """Fail this attempt of ``method`` seed ``seed`` as ``fault`` (:data:`FAULT_MODES`) says."""
    if fault == "raise":
        raise RuntimeError(f"injected fault: {method} seed {seed}")
    if fault == "exit":
        os._exit(3)
    if fault == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    raise UnknownNameError("fault", fault, FAULT_MODES)


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x).__name__)


def _run_dapg(common: dict[str, Any]) -> dict[str, Any]:
    """DAPG (:mod:`dereps.baselines.dapg`, released-code defaults) on the step-based task.

    ``rollouts`` episodes per update (hand_dapg's 200 unless given) and at most ``max_updates``
    updates, stopping at the first mean-action episode that meets the
    thresholds (as the REPS runs of the benchmark do).  ``kl_bound`` does not
    apply (DAPG's step is its normalised NPG step size).
    """
    from dereps.baselines.dapg import run_dapg
    from dereps.tasks.spec import load_task

    if common["backend"] != "kinematic":
        raise ConfigError("dapg runs on the step-based kinematic task only; use --backend kinematic")
    task = load_task(common["task"])
    demos = None
    if common.get("demos"):
        from dereps.demos.io import load_demonstrations
        from dereps.demos.timing import apply_timing

        demos = apply_timing(load_demonstrations(common["demos"]), task.timing.timing,
                             task.timing.idle_speed, task.timing.max_duration_ratio)
    res = run_dapg(task, seed=common["seed"], n_updates=common["max_updates"],
                   n_episodes=common["rollouts"], stop_at_threshold=True, demos=demos)
    return res.to_record(task)
