"""Learning figures of a run directory from its ``history.csv`` alone.

``dereps learn --no-figures`` (or a run made before a metric existed) leaves
no figures; this draws the reward and the thresholded metrics per update
(the same figures ``dereps learn`` writes) and copies ``summary.json`` and
``history.csv`` next to them, for ``docs/results/``.  Thresholds the
history has no column for (metrics newer than the run) are skipped.

Usage::

    .venv/bin/python benchmarks/plot_run.py RUN_DIR OUT_DIR
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path

from dereps.plots import metrics_figure, reward_figure
from dereps.tasks.spec import load_task


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="run directory written by dereps learn")
    ap.add_argument("out", type=Path, help="directory for the figures and copies")
    args = ap.parse_args()
    with open(args.run / "history.csv", newline="") as f:
        rows = list(csv.reader(f))
    header, data = rows[0], [[float(x) for x in r] for r in rows[1:]]
    summary = json.loads((args.run / "summary.json").read_text())
    task = load_task(summary["config"]["task"])
    args.out.mkdir(parents=True, exist_ok=True)
    reward_figure(args.out / "reward.png", header, data, title=f"{task.name} on {summary['backend']}")
    metrics_figure(args.out / "metrics.png", header, data,
                   {k: v for k, v in task.thresholds.items() if k in header})
    for name in ("summary.json", "history.csv"):
        shutil.copy(args.run / name, args.out / name)


if __name__ == "__main__":
    main()
