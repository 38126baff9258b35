"""The one atomic writer: a failed or killed write leaves the old file (or set) and no
temporary; the one npz writer is deterministic and never pickles."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dereps.atomic as atomic
from dereps.atomic import atomic_write_bytes, is_temporary, npz_bytes, replace_dir, temporary_dir
from dereps.errors import InvalidInputError


def test_npz_bytes_is_deterministic_and_pickle_free(tmp_path: Path) -> None:
    arrays = {"mean": np.arange(7.0), "names": np.array(["a", "bc"]), "n": np.array(3)}
    assert npz_bytes(arrays) == npz_bytes(dict(arrays))
    (tmp_path / "a.npz").write_bytes(npz_bytes(arrays))
    with np.load(tmp_path / "a.npz", allow_pickle=False) as z:
        for k, v in arrays.items():
            assert z[k].dtype == v.dtype
            np.testing.assert_array_equal(z[k], v)
    with pytest.raises(InvalidInputError, match="object dtype"):
        npz_bytes({"x": np.array([{}, 1], dtype=object)})


def test_atomic_write_leaves_the_old_file_when_writing_fails(tmp_path: Path, monkeypatch) -> None:
    p = tmp_path / "f.txt"
    atomic_write_bytes(p, b"old")

    def boom(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(p, b"new")
    assert p.read_bytes() == b"old"
    assert [q.name for q in tmp_path.iterdir()] == ["f.txt"]  # no temporary left behind


def test_the_temporaries_are_recognised(tmp_path: Path) -> None:
    with atomic.atomic_path(tmp_path / "summary.json") as tmp:
        assert is_temporary(tmp.name)
    assert is_temporary(temporary_dir(tmp_path / "set").name)
    assert not is_temporary("summary.json") and not is_temporary(".lock")


def _files(d: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in d.iterdir()}


def test_a_directory_is_replaced_in_one_step(tmp_path: Path, monkeypatch) -> None:
    """Watch the target at every file-system step of the replacement: it always holds
    the complete old set or the complete new one (two renames leave a moment with none)."""
    target = tmp_path / "set"
    target.mkdir()
    old = {f"demo_{i:03d}.csv": f"old {i}".encode() for i in range(3)}
    for k, v in old.items():
        (target / k).write_bytes(v)
    new = {f"demo_{i:03d}.csv": f"new {i}".encode() for i in range(2)}
    tmp = temporary_dir(target)
    for k, v in new.items():
        (tmp / k).write_bytes(v)
    seen = []

    def watch(fn):
        def wrapped(*args, **kwargs):
            seen.append(_files(target) if target.is_dir() else None)
            return fn(*args, **kwargs)
        return wrapped

    for name in ("rename", "replace"):
        monkeypatch.setattr(os, name, watch(getattr(os, name)))
    monkeypatch.setattr(atomic.shutil, "rmtree", watch(atomic.shutil.rmtree))
    replace_dir(tmp, target)
    monkeypatch.undo()
    seen.append(_files(target))
    assert seen and all(s in (old, new) for s in seen), seen
    assert _files(target) == new
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set"]


def _limited(limit: int):
    def preexec() -> None:  # a "full disk": writes beyond `limit` bytes fail with EFBIG
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


@pytest.mark.parametrize("name", ["set.h5", "set.npz", "set"])
def test_dereps_demos_on_a_full_disk_keeps_the_old_set(tmp_path: Path, name: str) -> None:
    """`dereps demos` that cannot write its file: one line, exit 2, the old set intact,
    no temporary (HDF5 used to print hundreds of lines and crash)."""
    target = tmp_path / name
    cli = [sys.executable, "-m", "dereps.cli", "demos", "--task", "assembly", "--out", str(target)]
    subprocess.run([*cli, "--n", "2"], check=True, capture_output=True)
    before = {p: p.read_bytes() for p in sorted(tmp_path.rglob("*")) if p.is_file()}
    r = subprocess.run([*cli, "--n", "30", "--seed", "1"], capture_output=True, text=True,
                       preexec_fn=_limited(4_000), timeout=300)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.stderr
    assert "File too large" in lines[0] or "No space" in lines[0]
    after = {p: p.read_bytes() for p in sorted(tmp_path.rglob("*")) if p.is_file()}
    assert after == before
    assert [p.name for p in tmp_path.iterdir()] == [name]


def test_a_figure_that_fails_to_save_keeps_the_previous_file(tmp_path: Path, monkeypatch) -> None:
    from dereps.plots import reward_figure

    header = ["update", "mean_reward", "sample_reward_mean", "sample_reward_ci95"]
    rows = [[0.0, -1.0, float("nan"), float("nan")], [1.0, -0.5, -0.7, 0.1]]
    path = reward_figure(tmp_path / "reward.png", header, rows)
    before = path.read_bytes()
    assert before.startswith(b"\x89PNG")

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(OSError, match="No space left"):
        reward_figure(path, header, rows[:1] * 2)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["reward.png"]
