"""``dereps render`` of a damaged run directory: one line and exit 2, never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dereps.atomic import npz_bytes
from dereps.cli import app

CONFIG = {"task": "assembly", "backend": "kinematic", "n_basis": 30}


@pytest.mark.parametrize(("summary", "match"), [
    ([1, 2], "summary.json was not written by dereps learn (its content is a JSON list, not an object)"),
    ("text", "its content is a JSON str"),
    ({"config": "assembly"}, "its config is a JSON str, not an object"),
    ({"config": [1]}, "its config is a JSON list"),
    ({}, "its config is a JSON NoneType"),
    ({"config": {"task": "assembly"}}, "its config lacks backend, n_basis"),
    ({"config": {**CONFIG, "rollouts": "many"}}, "rollouts must be an integer, got 'many'"),
    ({"config": {**CONFIG, "revisit": "yes"}}, "revisit must be true or false, got 'yes'"),
    ({"config": {**CONFIG, "demos": 5}}, "demos must be a string, got 5"),
    ({"config": {**CONFIG, "backend": {"a": 1}}}, "backend must be a string"),
])
def test_a_malformed_summary_is_one_line(tmp_path: Path, summary, match: str) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps(summary))
    (run / "policy.npz").write_bytes(npz_bytes({"mean": np.zeros(420), "cov": np.eye(420)}))
    r = CliRunner().invoke(app, ["render", str(run)], catch_exceptions=False)
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], r.stderr
    assert sorted(p.name for p in run.iterdir()) == ["policy.npz", "summary.json"]
