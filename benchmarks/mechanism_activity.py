"""How often each of dereps's mechanisms acts, from the per-update history of benchmark runs.

    python benchmarks/mechanism_activity.py docs/results/protocol-assembly-kinematic-main/eval/dereps/runs/dereps

Reads every ``seedNNN.json`` record of a ``dereps bench`` method directory and counts, per
run: updates, updates whose revisit rejected the step (``revisits``: the new mean rolled out
worse than the old one and the mean went back, Eq. 30), updates that searched an expanded space
(``expanded``: the factor of Eq. 31 applied), and the experience buffer's draws (``buffer_draws``,
Eq. 32) and size.  Prints a markdown table of the medians (IQR) over the runs and how many
runs each mechanism acted in at least once.
"""

from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import numpy as np


def _stats(x: list[float]) -> str:
    q1, m, q3 = np.percentile(x, [25, 50, 75])
    return f"{m:.0f} ({q1:.0f}-{q3:.0f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", help="directories of seedNNN.json benchmark records")
    args = ap.parse_args()
    for d in args.dirs:
        per: dict[str, list[float]] = {"updates": [], "rejected": [], "expanded": [], "draws": [],
                                       "buffer": []}
        for f in sorted(glob.glob(str(Path(d) / "seed*.json"))):
            h = json.loads(Path(f).read_text())["history"]
            cols = {k: i for i, k in enumerate(h["header"])}
            rows = [r for r in h["rows"] if r[cols["update"]] is not None and r[cols["update"]] >= 1]

            def col(name: str, rows: list = rows, cols: dict = cols) -> np.ndarray:
                return np.array([np.nan if r[cols[name]] is None else float(r[cols[name]])
                                 for r in rows])

            per["updates"].append(len(rows))
            per["rejected"].append(float(np.nansum(col("revisits"))))
            per["expanded"].append(float(np.nansum(col("expanded") > 0)))
            per["draws"].append(float(np.nansum(col("buffer_draws"))))
            per["buffer"].append(float(np.nanmax(col("buffer_size"))) if rows else 0.0)
        n = len(per["updates"])
        print(f"{d}: {n} runs\n")
        print("| | per run, median (IQR) | runs in which it acted |")
        print("|---|---|---|")
        print(f"| updates | {_stats(per['updates'])} | - |")
        for key, label in (("rejected", "updates rejected by revisiting (Eq. 30)"),
                           ("expanded", "updates with an expanded search space (Eq. 31)"),
                           ("draws", "experience-buffer draws (Eq. 32)"),
                           ("buffer", "experience-buffer size at the end")):
            print(f"| {label} | {_stats(per[key])} | {sum(v > 0 for v in per[key])}/{n} |")
        print()


if __name__ == "__main__":
    main()
