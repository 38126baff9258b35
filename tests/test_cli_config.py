"""``dereps config`` (which option came from where), the help text, the final report of
``dereps learn`` and ``dereps demos`` on an own task file without ``[demonstrator]``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dereps.cli import app
from dereps.config_sources import COMMAND_LINE, LIBRARY, explain_config
from dereps.learn.config import METHOD_DEFAULTS, METHODS, OPTIONS, LearnConfig
from dereps.tasks.spec import builtin_tasks, load_task

ROOT = Path(__file__).resolve().parents[1]
MY_TASK = ROOT / "examples" / "my_task.toml"
runner = CliRunner()


@pytest.mark.parametrize("task", [*builtin_tasks(), str(MY_TASK)])
@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_the_sources_describe_the_config_the_library_makes(task: str, backend: str) -> None:
    for method in (None, *METHODS):
        ex = explain_config(task, method=method, backend=backend)
        assert ex.config == LearnConfig.for_task(task, method=method, backend=backend)
        assert set(ex.sources) == set(OPTIONS)
        for name, value, source in ex.rows():
            if source == LIBRARY:  # nothing set it: the field default
                assert value == LearnConfig.__dataclass_fields__[name].default, (task, method, name)


def test_each_layer_is_named_where_it_wins() -> None:
    ex = explain_config("grasp", backend="kinematic", rollouts=60)
    assert ex.sources["rollouts"] == COMMAND_LINE and ex.config.rollouts == 60
    spec = load_task("grasp")
    per_backend = spec.learn["methods"][ex.method].get("backends", {}).get("kinematic", {})
    for key in per_backend:
        assert ex.sources[key] == f"task [learn.{ex.method}.kinematic]"
    ex = explain_config("assembly", method="gauss-newton", backend="kinematic")
    for key in set(METHOD_DEFAULTS["gauss-newton"]) - set(load_task("assembly").learn):
        assert ex.sources[key] == "method gauss-newton (METHOD_DEFAULTS)"
    assert ex.sources["revisit"] == "--method gauss-newton" and ex.method_source == COMMAND_LINE


def test_config_prints_every_option_and_its_source() -> None:
    r = runner.invoke(app, ["config", "--task", "grasp", "--backend", "kinematic", "--set", "rollouts=60",
                            "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert list(doc["options"]) == list(OPTIONS)
    assert doc["options"]["rollouts"] == {"value": 60, "source": COMMAND_LINE}
    assert doc["options"]["task"]["source"] == COMMAND_LINE
    table = runner.invoke(app, ["config"])
    assert table.exit_code == 0
    assert [ln.split()[0] for ln in table.stdout.splitlines()[2:]] == list(OPTIONS)
    assert "library default" in table.stdout.splitlines()[2]  # the task was not given


@pytest.mark.parametrize("args, expect", [
    (["--method", "nope"], "valid methods are"),
    (["--set", "nope=1"], "valid keys are"),
    (["--set", "rollouts=x"], "expected an integer"),
])
def test_config_refuses_bad_input_in_one_line(args: list[str], expect: str) -> None:
    r = runner.invoke(app, ["config", *args])
    assert r.exit_code == 2 and expect in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_help_shows_literal_brackets_real_defaults_and_no_bool_metavar() -> None:
    h = " ".join(runner.invoke(app, ["learn", "--help"]).stdout.split())  # unwrapped
    assert "[learn]" in h and "<bool>" not in h
    assert f"else {LearnConfig.rollouts}" in h and f"newton: {METHOD_DEFAULTS['gauss-newton']['rollouts']}" in h  # wrapped at its hyphen
    assert f"else {LearnConfig.max_updates}" in h
    assert "dereps config" in h


def test_demos_and_learn_on_the_own_task_file_meet_the_thresholds(tmp_path: Path) -> None:
    assert load_task(MY_TASK).demonstrator is None
    demos = tmp_path / "my_demos.h5"
    r = runner.invoke(app, ["demos", "--task", str(MY_TASK), "--out", str(demos)])
    assert r.exit_code == 0, r.output
    assert "derived from its grip and dock targets" in r.stdout and demos.exists()
    out = tmp_path / "run"
    r = runner.invoke(app, ["learn", "--task-file", str(MY_TASK), "--demos", str(demos),
                            "--backend", "kinematic", "--out", str(out), "--no-figures", "--quiet"])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["success"] and s["updates_to_threshold"] is not None
    thresholds = load_task(MY_TASK).thresholds
    assert all(s["metrics"][k] <= v for k, v in thresholds.items())
    # the report marks every thresholded metric, and only those, with its threshold
    lines = r.stdout.splitlines()
    assert "meets the task's thresholds" in lines[0]
    marked = {ln.split()[0]: ln.split()[-1] for ln in lines if ln.strip().endswith((" yes", " NO"))}
    assert marked == {k: "yes" for k in thresholds}
    assert "reached the threshold" not in r.stdout


def test_demos_says_why_it_cannot_derive_key_poses(tmp_path: Path) -> None:
    text = MY_TASK.read_text(encoding="utf-8").replace('label = "dock"\narm = 1', 'label = "grip"\narm = 1', 1)
    bad = tmp_path / "bad.toml"
    bad.write_text(text, encoding="utf-8")
    r = runner.invoke(app, ["demos", "--task", str(bad), "--out", str(tmp_path / "x.h5")])
    assert r.exit_code == 2 and "[demonstrator]" in r.stderr and "--demos" in r.stderr
    assert not (tmp_path / "x.h5").exists()
