"""Progress without a terminal: plain lines on stderr, throttled, silenced by --quiet."""

from __future__ import annotations

import io
import re
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from dereps.cli import app
from dereps.progress import PlainBenchProgress, PlainProgress

HEADER = ["update", "mean_reward", "grip_error_m", "success"]


class Clock:
    """A clock the test advances by hand, s."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_one_line_per_update_at_most_every_interval_and_always_the_last() -> None:
    clock, out = Clock(), io.StringIO()
    p = PlainProgress("mine dereps kinematic", 10, ["grip_error_m", "dock_m"], stream=out,
                      interval=2.0, clock=clock)
    p.start(0, [0, -1.5, 0.01, 0], HEADER)
    printed = []
    for u in range(1, 11):
        clock.t += 0.75  # an update every 0.75 s: a line every third update
        before = out.getvalue().count("\n")
        p.advance(u, [u, -1.0 / u, 0.01 / u, 0], HEADER)
        if out.getvalue().count("\n") > before:
            printed.append(u)
    assert printed == [3, 6, 9, 10]  # every >= 2 s, and the last update
    lines = out.getvalue().splitlines()
    assert lines[0] == "mine dereps kinematic: update 0/10, reward of the mean -1.5, grip_error_m 0.01, 0.0 s"
    assert lines[-1].startswith("mine dereps kinematic: update 10/10, reward of the mean -0.1,")
    assert all("\r" not in ln and "\x1b" not in ln for ln in lines)  # plain text for logs


def test_the_update_that_meets_the_thresholds_is_always_printed() -> None:
    clock, out = Clock(), io.StringIO()
    p = PlainProgress("x", 100, ["grip_error_m"], stream=out, interval=60.0, clock=clock)
    p.start(0, [0, -1.0, 0.1, 0], HEADER)
    p.advance(1, [1, -0.5, 0.05, 0], HEADER)
    p.advance(2, [2, -0.1, 0.001, 1], HEADER)
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and lines[1].startswith("x: update 2/100,") and "thresholds met" in lines[1]


def test_bench_lines_name_the_run_and_its_outcome() -> None:
    out = io.StringIO()
    p = PlainBenchProgress(4, 1, stream=out, clock=Clock())
    p.finished({"method": "dereps", "seed": 3, "updates_to_threshold": 12, "updates": 12})
    p.finished({"method": "reps", "seed": 0, "error": "RuntimeError: boom"})
    assert out.getvalue().splitlines() == [
        "bench: 2/4 runs done (dereps seed 3: threshold at update 12), 0.0 s",
        "bench: 3/4 runs done (reps seed 0: failed: RuntimeError: boom), 0.0 s",
    ]


def test_learn_without_a_terminal_prints_progress_lines_and_quiet_silences_them(tmp_path: Path) -> None:
    args = [sys.executable, "-m", "dereps.cli", "learn", "--backend", "kinematic", "--max-updates",
            "3", "--rollouts", "10", "--n-demos", "5", "--no-figures", "--no-stop-at-threshold"]
    r = subprocess.run([*args, "--out", str(tmp_path / "a")], capture_output=True, text=True,
                       timeout=300)  # stderr is a pipe, not a terminal
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if not ln.startswith("warning: ")]
    # the assembly's default method
    assert re.fullmatch(r"assembly gauss-newton kinematic: update 0/3, reward of the mean .*, \d+\.\d s", lines[0])
    assert lines[-1].startswith("assembly gauss-newton kinematic: update 3/3,")
    r = CliRunner().invoke(app, [*args[3:], "--out", str(tmp_path / "b"), "--quiet"])
    assert r.exit_code == 0 and "update" not in r.stderr
