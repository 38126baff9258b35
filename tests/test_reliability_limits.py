"""Every numeric option has a bound in :mod:`dereps.limits`, checked before work starts.

A value that would overflow a float (``prior_scale = 1e200``: squared), allocate
without limit (``search_spacing = 1e-9``: 2e9 key instants; ``--samples 1e9``,
``--rate 10000`` on a long task) or never end (``render --fps 1e8``) is one
line naming the option, with exit 2, before anything is written.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dereps.cli import app
from dereps.errors import ConfigError, DerepsError
from dereps.learn import LearnConfig, config_for_method, learn
from dereps.limits import MAX_FPS, MAX_KEY_INSTANTS, check_export

TASK_FILE = Path(__file__).resolve().parents[1] / "src" / "dereps" / "tasks" / "assembly.toml"
runner = CliRunner()


def _one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


@pytest.mark.parametrize(("key", "match"), [
    ("prior_scale", "prior_scale (the prior's std multiplier, at most 1000) must be a finite "
                    "number > 0, got 1e+200"),
    ("search_pos_std", "search_pos_std must be finite and >= 0, at most 10 m, got 1e+200"),
    ("search_rot_std", "search_rot_std must be finite and >= 0, at most 3.142 rad, got 1e+200"),
])
def test_a_huge_search_scale_is_one_line_on_the_command_line_and_in_learn(
        tmp_path: Path, key: str, match: str) -> None:
    out = tmp_path / "run"
    r = runner.invoke(app, ["learn", "--method", "dereps", "--set", f"{key}=1e200", "--out",
                            str(out), "--no-figures", "--quiet"], catch_exceptions=False)
    assert r.exit_code == 2, r.output
    assert _one_line(r.stderr) == f"error: {match}"
    assert not out.exists()
    task = tmp_path / "t.toml"
    text = TASK_FILE.read_text()
    assert "\n[learn]\n" in text
    task.write_text(text.replace("\n[learn]\n", f"\n[learn]\n{key} = 1e200\n", 1))
    with pytest.raises(DerepsError, match=re.escape(f"t.toml: [learn]: {match}")):
        LearnConfig.for_task(str(task))


def test_a_tiny_search_spacing_is_refused_before_any_key_instant_is_made(tmp_path: Path) -> None:
    r = runner.invoke(app, ["learn", "--task", "grasp", "--set", "search_spacing=1e-9", "--out",
                            str(tmp_path / "run"), "--no-figures", "--quiet"],
                      catch_exceptions=False)
    assert r.exit_code == 2, r.output
    line = _one_line(r.stderr)
    assert line.startswith("error: search_spacing = 1e-09 s puts ") and \
        f"the limit is {MAX_KEY_INSTANTS}: raise search_spacing to at least" in line
    assert not (tmp_path / "run").exists()
    # the library's own entry (a LearnConfig made directly, then learn) refuses it as well
    cfg = LearnConfig(task="grasp", search_pos_std=1e-3, search_spacing=1e-9)
    with pytest.raises(ConfigError, match="key instants"):
        learn(cfg)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("lim")
    shutil.copy(TASK_FILE, tmp / "a.toml")
    out = tmp / "run"
    learn(config_for_method("promp-condition", task=str(tmp / "a.toml"), backend="kinematic"),
          out, figures=False)
    return out


@pytest.mark.parametrize(("args", "match"), [
    (["--samples", "1000000000"], "an export of 1000000001 trajectories (--samples 1000000000) "),
    (["--rate", "10000", "--samples", "100"], "lower --samples"),
    (["--rate", "10001"], "rate (Hz) must be a number in (0, 10000], got 10001.0"),
])
def test_an_export_beyond_memory_is_one_line_before_any_work(run_dir: Path, tmp_path: Path,
                                                            args: list[str], match: str) -> None:
    r = runner.invoke(app, ["export", str(run_dir), "--out", str(tmp_path / "x"), *args],
                      catch_exceptions=False)
    assert r.exit_code == 2, r.output
    assert match in _one_line(r.stderr)
    assert not (tmp_path / "x").exists()


def test_the_export_bound_names_the_rate_for_one_long_trajectory() -> None:
    check_export(n_trajectories=1, n_points=600 * 1000 + 1, n_joints=14)  # 600 s at 1 kHz: fine
    with pytest.raises(ConfigError, match=r"points per trajectory .*: lower --rate"):
        check_export(n_trajectories=1, n_points=600 * 10_000 + 1, n_joints=14)


@pytest.mark.parametrize(("fps", "match"), [
    ("100000000", f"fps must be an integer in [1, {MAX_FPS}], got 100000000"),
    ("0", "fps must be an integer >= 1, got 0"),
])
def test_render_fps_is_bounded_before_the_run_is_read(tmp_path: Path, fps: str, match: str) -> None:
    r = runner.invoke(app, ["render", str(tmp_path / "no-run"), "--fps", fps],
                      catch_exceptions=False)
    assert r.exit_code == 2, r.output
    assert _one_line(r.stderr) == f"error: {match}"
