"""Checkpoints: atomic, checksummed, never replaced by a bad one; corruption is detected
and a run resumes from the previous good checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dereps.checkpoint import (
    load_checkpoint,
    npz_bytes,
    previous_path,
    save_checkpoint,
)
from dereps.errors import CheckpointError
from dereps.learn import LearnConfig, learn

FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def arrays(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"mean": rng.normal(size=7), "cov": np.eye(3) * rng.uniform(1, 2),
            "updates": np.array(seed), "names": np.array(["a", "bc"])}


def assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert set(a) == set(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape
        np.testing.assert_array_equal(a[k], b[k])


def test_round_trip_is_exact_and_keeps_the_previous(tmp_path: Path) -> None:
    p = tmp_path / "checkpoint.npz"
    save_checkpoint(p, arrays(1), {"updates": 1, "rng": "x"})
    assert not previous_path(p).exists()
    save_checkpoint(p, arrays(2), {"updates": 2})
    data, meta = load_checkpoint(p)
    assert_same(data, arrays(2)) and meta == {"updates": 2}
    prev, pmeta = load_checkpoint(previous_path(p))
    assert_same(prev, arrays(1)) and pmeta["updates"] == 1
    assert previous_path(p).name == "checkpoint.prev.npz"
    assert sorted(q.name for q in tmp_path.iterdir()) == ["checkpoint.npz", "checkpoint.prev.npz"]


def test_save_refuses_object_and_reserved_arrays(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="object dtype"):
        save_checkpoint(tmp_path / "c.npz", {"x": np.array([None])}, {})
    with pytest.raises(CheckpointError, match="reserved"):
        save_checkpoint(tmp_path / "c.npz", {"__meta__": np.zeros(1)}, {})
    assert not (tmp_path / "c.npz").exists()


def test_a_file_that_is_not_an_npz_is_reported_without_numpy_s_pickle_hint(tmp_path: Path) -> None:
    import pickle

    p = tmp_path / "checkpoint.npz"
    for blob in (pickle.dumps({"a": 1}), b"\x93NUMPY" + b"\0" * 40, b"hello"):
        p.write_bytes(blob)
        with pytest.raises(CheckpointError, match=r"not an .npz archive \(no zip header\)") as exc:
            load_checkpoint(p)
        assert "pickle" not in str(exc.value)


def _tamper(path: Path, key: str, value: np.ndarray) -> None:
    """Rewrite one array with a valid zip and npy, keeping the old checksum."""
    with np.load(path, allow_pickle=False) as z:
        data = dict(z)
    data[key] = value
    path.write_bytes(npz_bytes(data))


def test_corruption_is_detected(tmp_path: Path) -> None:
    p = tmp_path / "checkpoint.npz"
    save_checkpoint(p, arrays(1), {"updates": 1})
    good = p.read_bytes()
    _tamper(p, "mean", arrays(1)["mean"] + 1e-12)
    with pytest.raises(CheckpointError, match=r"corrupted \(checksum mismatch\)"):
        load_checkpoint(p)
    p.write_bytes(good)
    _tamper(p, "__meta__", np.array(json.dumps({"updates": 99})))
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(p)
    p.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="unreadable or truncated"):
        load_checkpoint(p)
    p.write_bytes(b"")
    with pytest.raises(CheckpointError, match="unreadable or truncated"):
        load_checkpoint(p)
    p.write_bytes(npz_bytes(arrays(1)))  # a plain npz: no checksum
    with pytest.raises(CheckpointError, match="has no checksum"):
        load_checkpoint(p)
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "missing.npz")


def test_a_bad_current_checkpoint_never_replaces_a_good_previous(tmp_path: Path) -> None:
    p = tmp_path / "checkpoint.npz"
    save_checkpoint(p, arrays(1), {"updates": 1})
    save_checkpoint(p, arrays(2), {"updates": 2})
    p.write_bytes(p.read_bytes()[:100])  # update 2 truncated on disk
    save_checkpoint(p, arrays(3), {"updates": 3})
    assert load_checkpoint(p)[1]["updates"] == 3
    assert load_checkpoint(previous_path(p))[1]["updates"] == 1  # still the good one


@FUZZ
@given(data=st.data())
def test_fuzzed_checkpoint_loads_identically_or_raises_checkpoint_error(tmp_path_factory, data) -> None:
    """Random byte flips, truncations and insertions: never another exception, and
    never a checkpoint that loads with different content."""
    d = tmp_path_factory.mktemp("fz")
    p = d / "checkpoint.npz"
    save_checkpoint(p, arrays(4), {"updates": 4})
    blob = bytearray(p.read_bytes())
    op = data.draw(st.sampled_from(["flip", "truncate", "insert", "zero"]))
    i = data.draw(st.integers(0, len(blob) - 1))
    if op == "flip":
        blob[i] ^= data.draw(st.integers(1, 255))
    elif op == "truncate":
        del blob[i:]
    elif op == "insert":
        blob[i:i] = data.draw(st.binary(min_size=1, max_size=16))
    else:
        n = data.draw(st.integers(1, 4096))
        blob[i:i + n] = bytes(len(blob[i:i + n]))
    p.write_bytes(bytes(blob))
    try:
        got, meta = load_checkpoint(p)
    except CheckpointError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert_same(got, arrays(4)) and meta == {"updates": 4}  # the flip hit padding/metadata


# ------------------------------------------------------- learn falls back
def _cfg(**kw) -> LearnConfig:
    return LearnConfig(task="assembly", backend="kinematic", max_updates=5, rollouts=16,
                       stop_at_threshold=False, seed=2, **kw)


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ck") / "run"
    learn(_cfg(), out, figures=False)
    return out


@pytest.mark.parametrize("damage", ["truncate", "flip", "tamper"])
def test_resume_from_a_corrupted_checkpoint_uses_the_previous_one(
        tmp_path: Path, finished: Path, capfd, damage: str) -> None:
    """A run stopped after update 3 whose checkpoint is then damaged resumes from
    update 2 (checkpoint.prev.npz), says so, and ends as the undisturbed run."""
    out = tmp_path / "run"
    learn_until(_cfg(), out, 3)
    ck = out / "checkpoint.npz"
    assert load_checkpoint(ck)[1]["updates"] == 3
    blob = bytearray(ck.read_bytes())
    if damage == "truncate":
        ck.write_bytes(bytes(blob[: len(blob) - 1000]))
        why = "unreadable or truncated"
    elif damage == "flip":
        blob[len(blob) // 2] ^= 0xFF
        ck.write_bytes(bytes(blob))
        why = "unreadable or truncated"  # the zip CRC catches it first
    else:
        with np.load(ck) as z:
            mean = z["search.mean"].copy()
        mean[0] += 1e-9
        _tamper(ck, "search.mean", mean)
        why = "checksum mismatch"
    capfd.readouterr()
    learn(_cfg(), out, resume=True, figures=False)
    err = capfd.readouterr().err
    assert why in err and "resuming from the previous checkpoint checkpoint.prev.npz (update 2)" in err
    for name in ("history.csv", "policy.npz", "trajectory.npz"):
        assert (out / name).read_bytes() == (finished / name).read_bytes(), name


def test_both_checkpoints_bad_is_reported(tmp_path: Path) -> None:
    out = tmp_path / "run"
    learn_until(_cfg(), out, 2)
    for name in ("checkpoint.npz", "checkpoint.prev.npz"):
        (out / name).write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="the previous checkpoint is bad too") as info:
        learn(_cfg(), out, resume=True, figures=False)
    assert "\n" not in str(info.value)


def test_a_checkpoint_of_another_program_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    save_checkpoint(out / "checkpoint.npz", {"x": np.zeros(2)}, {"config": _cfg().to_json()})
    with pytest.raises(CheckpointError, match="it was not written by learn"):
        learn(_cfg(), out, resume=True, figures=False)


class _Stop(Exception):
    pass


def learn_until(config: LearnConfig, out: Path, n: int) -> None:
    """Run until update ``n`` is checkpointed, then stop (as if killed)."""

    def stop(update: int, row: dict) -> None:
        if update >= n:
            raise _Stop

    with pytest.raises(_Stop):
        learn(config, out, figures=False, progress=stop)


def test_a_checkpoint_with_the_rng_state_is_written_after_every_update(tmp_path: Path) -> None:
    out = tmp_path / "run"
    seen = []

    def check(update: int, row: dict) -> None:  # called right after the update's save
        state, meta = load_checkpoint(out / "checkpoint.npz")
        rng = json.loads(meta["rng"])
        assert rng["bit_generator"] == "PCG64" and "state" in rng
        assert int(state["search.updates"]) == meta["updates"] == update
        assert state["history"].shape[0] == update + 1
        if update > 1:
            assert load_checkpoint(out / "checkpoint.prev.npz")[1]["updates"] == update - 1
        assert not list(out.glob(".*.tmp"))
        seen.append(update)

    learn(_cfg(), out, figures=False, progress=check)
    assert seen == [1, 2, 3, 4, 5]


_BAD_VALUES = ["7", None, float("inf"), -1, True, [1], {"a": 1}, 2**70, 1.5]


@pytest.mark.parametrize("key", ["updates", "n_rollouts", "first_success", "max_kl", "wall_s",
                                 "rng", "config", "task_sha256", "demos_sha256"])
def test_checkpoint_meta_of_a_wrong_type_or_range_is_refused(tmp_path: Path, finished: Path,
                                                             key: str) -> None:
    """A checkpoint with a valid checksum whose meta values are strings, null, inf (1e400
    in the JSON), negative, booleans or containers: CheckpointError naming the field,
    before anything is written (they gave tracebacks or garbage in summary.json)."""
    ck = finished / "checkpoint.npz"
    state, meta = load_checkpoint(ck)
    for i, value in enumerate(_BAD_VALUES):
        if key == "first_success" and value is None:
            continue  # valid: never reached the threshold
        if key in ("max_kl", "wall_s") and value in (1.5, 2**70):
            continue  # valid
        if key in ("rng", "task_sha256", "demos_sha256") and isinstance(value, str):
            continue
        out = tmp_path / f"run{i}"
        out.mkdir()
        save_checkpoint(out / "checkpoint.npz", state, {**meta, key: value})
        with pytest.raises(CheckpointError, match=f"meta field '{key}'|lacks '{key}'|"
                           "different configuration") as info:
            learn(_cfg(), out, resume=True, figures=False)
        assert "\n" not in str(info.value)
        assert sorted(p.name for p in out.iterdir()) == ["checkpoint.npz"], value
