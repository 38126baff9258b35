"""Tests of the one history schema (dereps.history) shared by the learning loop and DAPG."""

from __future__ import annotations

import dataclasses

import numpy as np

from dereps import history
from dereps.learn import LearnConfig, learn
from dereps.search.base import UpdateDiagnostics
from dereps.tasks.reward import metric_names
from dereps.tasks.spec import load_task


def test_the_search_columns_are_fields_of_the_update_diagnostics() -> None:
    fields = {f.name for f in dataclasses.fields(UpdateDiagnostics)}
    assert set(history.SEARCH_COLUMNS) <= fields


def test_rows_follow_the_columns_and_fill_missing_entries_with_nan() -> None:
    cols = history.header(("kl",), ["grip_m"])
    assert cols == [*history.LEADING, "kl", *history.TRAILING, "grip_m"]
    r = history.row(cols, {"grip_m": 2e-3, "update": 4, "success": True, "extra": 9.0})
    assert len(r) == len(cols) and all(isinstance(x, float) for x in r)
    assert r[cols.index("update")] == 4.0 and r[cols.index("success")] == 1.0
    assert r[-1] == 2e-3
    assert np.isnan(r[cols.index("kl")]) and np.isnan(r[cols.index("mean_reward")])


def test_a_learn_run_writes_the_schema(tmp_path) -> None:
    cfg = LearnConfig(task="assembly", backend="kinematic", max_updates=1, rollouts=10,
                      stop_at_threshold=False)
    learn(cfg, tmp_path / "r", figures=False)
    header = (tmp_path / "r" / "history.csv").read_text().splitlines()[0].split(",")
    assert header == history.header(history.SEARCH_COLUMNS, metric_names(load_task("assembly")))
