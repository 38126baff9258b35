"""Export learned runs with the defaults and replay the exports on MuJoCo (issue 25's loop).

    python benchmarks/export_replay.py runs/retime/assembly-s100 runs/retime/grasp-s100 ...

For each run directory: ``dereps export RUN --out RUN-export`` with no other
option (refused, writing nothing, if the skill leaves the robot's limits), then
``dereps replay`` of that export: the exported per-arm joint trajectories and
gripper timeline executed on MuJoCo and scored by the run's task.  Prints a
markdown table: export written or refused, home segment, largest use of each
joint limit in the export, replay met the thresholds, and the largest
difference between the replay's metrics and the run's own final metrics.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dereps.errors import DerepsError
from dereps.export import export_run
from dereps.replay import replay_export


def row(run: Path) -> str:
    """One markdown row for ``run``."""
    s = json.loads((run / "summary.json").read_text())
    out = run.parent / f"{run.name}-export"
    head = f"| {s['task']} | {s['seed']} | {'met' if s['success'] else 'missed'} ({s['rollouts']}) |"
    try:
        res = export_run(run, out, overwrite=True)
    except DerepsError as exc:
        return head + f" refused: {exc} | - | - | - |"
    u = res.usage
    rep = replay_export(out)
    worst = max(((k, abs(rep.metrics[k] - v)) for k, v in s["metrics"].items()
                 if k in rep.metrics and k in rep.thresholds), key=lambda kv: kv[1])
    failed = [k for k, ok in rep.passed.items() if not ok]
    return (head + f" written, home {res.home_duration[0]:.3f} s, "
            f"{res.duration[0]:.2f} s in all | {u['velocity']:.2f} / {u['acceleration']:.2f} / "
            f"{u['jerk']:.2f} | {'meets the thresholds' if rep.success else 'misses ' + ', '.join(failed)}"
            f" | {worst[0]} {worst[1]:.2g} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories of dereps learn")
    args = ap.parse_args()
    print("| task | seed | learn (rollouts) | dereps export | export's speed / accel. / jerk usage "
          "| dereps replay on MuJoCo | largest replay - run metric difference |")
    print("|---|---|---|---|---|---|---|")
    for run in args.runs:
        if (run / "summary.json").is_file():
            print(row(run), flush=True)


if __name__ == "__main__":
    main()
