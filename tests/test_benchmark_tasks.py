"""The benchmark task files under ``benchmarks/tasks``: each is a built-in task with named changes only."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from dereps.tasks.spec import load_task

ROOT = Path(__file__).resolve().parents[1]
BUILTIN = ROOT / "src" / "dereps" / "tasks"

#: benchmark task file -> (the built-in task it copies, the tables it changes)
CHANGED = {"assembly-paper.toml": ("assembly.toml", {"thresholds", "reward"})}


@pytest.mark.parametrize("name", sorted(CHANGED))
def test_only_the_named_tables_differ(name: str) -> None:
    base_name, tables = CHANGED[name]
    ours = tomllib.loads((ROOT / "benchmarks" / "tasks" / name).read_text())
    base = tomllib.loads((BUILTIN / base_name).read_text())
    assert set(ours) == set(base)
    differ = {k for k in base if ours[k] != base[k]}
    assert differ == tables


def test_paper_criterion_scores_the_grippers() -> None:
    task = load_task(ROOT / "benchmarks" / "tasks" / "assembly-paper.toml")
    assert set(task.thresholds) == {"grip_error_m", "dock_error_m", "joint_position_usage",
                                    "joint_speed_usage", "joint_accel_usage", "joint_jerk_usage"}
    assert task.thresholds["grip_error_m"] == pytest.approx(2e-3)
    assert task.thresholds["dock_error_m"] == pytest.approx(1e-3)
    raw = tomllib.loads((ROOT / "benchmarks" / "tasks" / "assembly-paper.toml").read_text())
    assert raw["reward"]["form"] == "eq34"
