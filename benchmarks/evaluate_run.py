"""Re-score a finished run's final mean under the task's current criteria.

A run's ``summary.json`` holds the metrics the code of its day computed;
after the task's criteria grow (a new metric, a new threshold), this rolls
the learned mean out once more on the run's backend and prints every metric,
the reward and the success under today's task file, as JSON.

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/evaluate_run.py RUN_DIR [--backend mujoco]
"""

from __future__ import annotations

import argparse
import json

from dereps.run import load_run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="run directory written by dereps learn")
    ap.add_argument("--backend", default=None, help="backend of the rollout (default: the run's)")
    args = ap.parse_args()
    run = load_run(args.run, backend=args.backend)
    ev, _ = run.skill.evaluate(run.mean[None])
    print(json.dumps({"task": run.skill.task.name, "backend": run.config.backend,
                      "success": bool(ev.success[0]), "reward": float(ev.rewards[0]),
                      "metrics": ev.sample(0), "thresholds": dict(run.skill.task.thresholds)},
                     indent=1))


if __name__ == "__main__":
    main()
