"""TensorBoard scalars of a run (``--tensorboard DIR``): the history, exactly, and nothing else changed.

The event files are read back here without TensorBoard: TFRecord framing
(length, masked CRC-32C of the length and of the data, checked with a CRC
computed here) and ``Event`` protobufs parsed with tensorboardX's own classes.
"""

from __future__ import annotations

import csv
import math
import struct
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dereps.cli import app
from dereps.errors import ConfigError
from dereps.learn import LearnConfig, learn
from dereps.tracking import NullTracker, history_tracker

RUN = ("learn", "--task", "assembly", "--backend", "kinematic", "--max-updates", "2",
       "--rollouts", "16", "--no-stop-at-threshold", "--seed", "3", "--no-figures", "--quiet")


def cfg(**kw) -> LearnConfig:
    base = dict(task="assembly", backend="kinematic", max_updates=2, rollouts=16,
                stop_at_threshold=False, seed=3)
    base.update(kw)
    return LearnConfig(**base)


def _crc32c_table() -> list[int]:
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc32c_table()


def masked_crc32c(data: bytes) -> int:
    """TFRecord's checksum: CRC-32C (Castagnoli), rotated and offset."""
    c = 0xFFFFFFFF
    for b in data:
        c = _TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    c ^= 0xFFFFFFFF
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def read_scalars(logdir: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of every event file in ``logdir``: tag -> [(step, value), ...] in file order."""
    from tensorboardX.proto import event_pb2, types_pb2

    files = sorted(logdir.glob("events.out.tfevents.*"))
    assert files, f"no event file in {logdir}"
    scalars: dict[str, list[tuple[int, float]]] = {}
    for path in files:
        data, pos = path.read_bytes(), 0
        while pos < len(data):
            header = data[pos:pos + 8]
            (length,) = struct.unpack("<Q", header)
            (crc,) = struct.unpack("<I", data[pos + 8:pos + 12])
            assert crc == masked_crc32c(header), "length checksum"
            record = data[pos + 12:pos + 12 + length]
            (crc,) = struct.unpack("<I", data[pos + 12 + length:pos + 16 + length])
            assert len(record) == length and crc == masked_crc32c(record), "data checksum"
            pos += 16 + length
            event = event_pb2.Event.FromString(record)
            for v in event.summary.value:
                assert v.metadata.plugin_data.plugin_name == "scalars"
                assert v.tensor.dtype == types_pb2.DT_DOUBLE and len(v.tensor.double_val) == 1
                scalars.setdefault(v.tag, []).append((event.step, v.tensor.double_val[0]))
    return scalars


def read_csv(path: Path) -> tuple[list[str], list[list[float]]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [[float(x) for x in r] for r in rows[1:]]


def expected_scalars(header: list[str], rows: list[list[float]]) -> dict[str, list[tuple[int, float]]]:
    """What the event files must hold: each finite entry against its update and its rollouts."""
    want: dict[str, list[tuple[int, float]]] = {}
    for r in rows:
        d = dict(zip(header, r, strict=True))
        for c, v in d.items():
            if math.isfinite(v) and c != "update":
                want.setdefault(f"update/{c}", []).append((int(d["update"]), v))
            if math.isfinite(v) and c not in ("update", "rollouts"):
                want.setdefault(f"rollouts/{c}", []).append((int(d["rollouts"]), v))
    return want


def test_the_scalars_equal_the_history_and_the_run_is_unchanged(tmp_path: Path) -> None:
    pytest.importorskip("tensorboardX")
    tb = tmp_path / "tb"
    r = CliRunner().invoke(app, [*RUN, "--out", str(tmp_path / "run"), "--tensorboard", str(tb)],
                           catch_exceptions=False)
    assert r.exit_code == 0, r.output
    header, rows = read_csv(tmp_path / "run" / "history.csv")
    assert [int(r[0]) for r in rows] == [0, 1, 2]
    got = read_scalars(tb)
    assert got == expected_scalars(header, rows)  # exact float64, NaN entries absent
    metric = header[-1]
    assert {"update/mean_reward", "update/sample_reward_mean", "update/sample_reward_ci95",
            "update/kl", "update/rollouts", f"update/{metric}", f"rollouts/{metric}"} <= set(got)
    assert [s for s, _ in got["update/kl"]] == [1, 2]  # row 0 has no sample statistics

    # the same run without tracking: the same files, byte for byte
    r = CliRunner().invoke(app, [*RUN, "--out", str(tmp_path / "plain")], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    for name in ("history.csv", "policy.npz", "trajectory.npz", "demos.npz"):
        assert (tmp_path / "run" / name).read_bytes() == (tmp_path / "plain" / name).read_bytes()
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == sorted(
        p.name for p in (tmp_path / "plain").iterdir())


def test_a_resumed_run_appends_the_updates_it_performs(tmp_path: Path) -> None:
    pytest.importorskip("tensorboardX")
    tb, out = tmp_path / "tb", tmp_path / "run"
    learn(cfg(max_updates=1), out, figures=False, tensorboard=tb)
    res = learn(cfg(max_updates=2), out, resume=True, figures=False, tensorboard=tb)
    header, rows = list(res.history_header), [list(r) for r in res.history]
    got = read_scalars(tb)
    assert got == expected_scalars(header, rows)
    assert [s for s, _ in got["update/mean_reward"]] == [0, 1, 2]


def test_without_tensorboardx_the_option_is_one_line_naming_the_extra(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # import fails
    with pytest.raises(ConfigError, match=r"^--tensorboard needs tensorboardX: pip install 'dereps\[track\]'$"):
        learn(cfg(), tmp_path / "run", tensorboard=tmp_path / "tb")
    assert not (tmp_path / "run").exists() and not (tmp_path / "tb").exists()
    r = CliRunner().invoke(app, [*RUN, "--out", str(tmp_path / "run"), "--tensorboard", str(tmp_path / "tb")])
    assert r.exit_code == 2
    assert "pip install 'dereps[track]'" in r.output and len(r.output.strip().splitlines()) == 1
    assert isinstance(history_tracker(None), NullTracker)  # no option, no import


def test_the_crc_is_the_castagnoli_one() -> None:
    # CRC-32C check value of "123456789" (RFC 3720), before masking
    c = 0xFFFFFFFF
    for b in b"123456789":
        c = _TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    assert c ^ 0xFFFFFFFF == 0xE3069283
    assert masked_crc32c(b"") == 0xA282EAD8  # the mask of CRC 0
