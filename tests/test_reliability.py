"""Kill and resume: ``dereps learn`` killed at a random update (SIGKILL) or interrupted
(SIGINT, Ctrl-C) and resumed ends bitwise like an uninterrupted run.

Each run is a real ``dereps learn`` subprocess on the kinematic backend.  The
update at which it is killed is drawn from a seeded generator; the test waits
until ``history.csv`` shows that update (the checkpoint is written just
before it), then sends the signal, so the signal lands anywhere in the next
update: during sampling, the physics, the REPS update or a checkpoint write.
"""

from __future__ import annotations

import csv
import os
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

# one xdist worker for the module: its fixtures (runs of the real CLI) are computed once
pytestmark = pytest.mark.xdist_group("kill-resume")

UPDATES = 15
ARGS = ["learn", "--task", "assembly", "--backend", "kinematic", "--no-stop-at-threshold",
        "--max-updates", str(UPDATES), "--rollouts", "16", "--seed", "7", "--no-figures", "--quiet"]
COMPARED = ("policy.npz", "history.csv", "trajectory.npz", "demos.npz")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def _default_sigint() -> None:  # a parent that ignores SIGINT must not make the child ignore it
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def dereps(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "dereps.cli", *args], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint, **kw)


def run(*args: str) -> subprocess.CompletedProcess:
    p = dereps(*args)
    out, err = p.communicate(timeout=300)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def history_rows(out: Path) -> int:
    try:
        with open(out / "history.csv", newline="") as f:
            return max(0, sum(1 for _ in csv.reader(f)) - 1)
    except FileNotFoundError:
        return 0


def signal_at_update(out: Path, update: int, sig: int, *extra: str,
                     again: int | None = None) -> subprocess.CompletedProcess:
    """Start the run, send ``sig`` once update ``update`` is on disk, wait for the exit.

    ``again``: a second signal, sent every 2 ms for 40 ms after the first.
    """
    p = dereps(*ARGS, "--out", str(out), *extra)
    try:
        while history_rows(out) < update + 1:  # rows: update 0 .. update
            if p.poll() is not None:
                pytest.fail(f"the run ended before update {update}: {p.stderr.read()}")
            try:
                p.wait(timeout=0.005)
            except subprocess.TimeoutExpired:
                pass
        p.send_signal(sig)
        for _ in range(20 if again is not None else 0):
            try:
                p.wait(timeout=0.002)
                break
            except subprocess.TimeoutExpired:
                p.send_signal(again)
        o, e = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return subprocess.CompletedProcess(p.args, p.returncode, o, e)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "run"
    r = run(*ARGS, "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert history_rows(out) == UPDATES + 1
    return out


def assert_same_files(a: Path, b: Path) -> None:
    for name in COMPARED:
        assert (a / name).read_bytes() == (b / name).read_bytes(), f"{name} differs"


def test_sigkill_at_random_updates_then_resume_is_bitwise_identical(
        tmp_path: Path, uninterrupted: Path) -> None:
    """Killed twice (the second time while resumed), then resumed to the end."""
    rng = np.random.default_rng(20261215)
    first, second = sorted(int(u) for u in rng.choice(np.arange(2, UPDATES - 1), 2, replace=False))
    out = tmp_path / "run"
    r = signal_at_update(out, first, signal.SIGKILL)
    assert r.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists()
    assert first <= history_rows(out) - 1 < UPDATES
    r = signal_at_update(out, second, signal.SIGKILL, "--resume")
    assert r.returncode == -signal.SIGKILL
    assert second <= history_rows(out) - 1 < UPDATES
    r = run(*ARGS, "--out", str(out), "--resume")
    assert r.returncode == 0, r.stderr
    assert_same_files(out, uninterrupted)
    assert not list(out.glob(".*.tmp")) and not list(out.glob(".*.link"))  # stale temporaries removed


def test_a_killed_run_refuses_a_fresh_start_without_resume(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = signal_at_update(out, 1, signal.SIGKILL)
    assert r.returncode == -signal.SIGKILL
    r = run(*ARGS, "--out", str(out))
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"error: output directory {out} already holds files (another run?); "
        "pass --resume to continue it or --force to overwrite it"]


def test_sigint_exits_cleanly_with_the_resume_command(tmp_path: Path, uninterrupted: Path) -> None:
    rng = np.random.default_rng(7)
    update = int(rng.integers(2, UPDATES - 2))
    out = tmp_path / "run"
    r = signal_at_update(out, update, signal.SIGINT)
    assert r.returncode == 130, r.stderr
    assert "Traceback" not in r.stderr
    # the built-in assembly is too fast for the Panda's wrists: warned about first
    lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("warning: ")]
    done = history_rows(out) - 1
    assert update <= done < UPDATES
    assert lines[0] == f"interrupted; the checkpoint of update {done} is intact. Resume with:"
    cmd = shlex.split(lines[1])
    assert cmd[0] == "dereps" and cmd[-1] == "--resume" and cmd[1:-1] == [*ARGS, "--out", str(out)]
    # the checkpoint and history.csv of the same update are on disk together
    from dereps.checkpoint import load_checkpoint

    assert load_checkpoint(out / "checkpoint.npz")[1]["updates"] == done
    r = run(*cmd[1:])  # the printed command, verbatim
    assert r.returncode == 0, r.stderr
    assert_same_files(out, uninterrupted)


def test_sigterm_is_handled_like_ctrl_c(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = signal_at_update(out, 2, signal.SIGTERM)
    assert r.returncode == 143, r.stderr
    assert "Traceback" not in r.stderr and "Resume with:" in r.stderr


@pytest.mark.parametrize(("first", "second"), [(signal.SIGINT, signal.SIGINT),
                                               (signal.SIGINT, signal.SIGTERM),
                                               (signal.SIGTERM, signal.SIGINT)])
def test_a_second_signal_right_after_the_first_is_ignored(tmp_path: Path, first: int,
                                                          second: int) -> None:
    """An impatient double Ctrl-C (or a SIGTERM after it): the exit code of the first
    signal, the resume message, no traceback (the second used to interrupt the handler
    or kill the process by the signal)."""
    r = signal_at_update(tmp_path / "run", 2, first, again=second)
    e = r.stderr
    # blocked while a checkpoint is written, both may be pending: the kernel then delivers
    # the lower number (SIGINT) first, and that one counts
    assert r.returncode in (128 + first, 128 + min(first, second)), e
    assert "Traceback" not in e and "Error" not in e, e
    lines = [ln for ln in e.strip().splitlines() if not ln.startswith("warning: ")]  # joint speeds
    assert lines[0].startswith("interrupted; the checkpoint of update ") and lines[-1].endswith("--resume"), e
    r = run(*shlex.split(lines[-1])[1:])
    assert r.returncode == 0, r.stderr
