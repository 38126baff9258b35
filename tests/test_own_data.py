"""A new user's path end to end: their own task file (no ``[demonstrator]``) and
recorded demonstrations in every format, ``learn`` with every method including the
LfD-only baseline, and ``bench --demos`` (which records what it used)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dereps.bench import BenchConfig, run_bench
from dereps.cli import app
from dereps.demos import load_demonstrations, save_demonstrations
from dereps.errors import TaskFileError
from dereps.feasibility import skill_poses
from dereps.learn import config_for_method, demos_digest, learn
from dereps.promp import GaussianBasis, ProMP
from dereps.run import load_run
from dereps.skill import condition_on_task, synthesize_demos
from dereps.tasks.spec import load_task

from .own_data import recordings, write_task

runner = CliRunner()


@pytest.fixture(scope="module")
def own(tmp_path_factory) -> dict[str, Path]:
    """The user's task file and their 30 recordings in npz, CSV and HDF5."""
    tmp = tmp_path_factory.mktemp("own")
    demos = recordings(tmp)
    paths = {"task": write_task(tmp / "my.toml")}
    for fmt, name in (("npz", "demos.npz"), ("csv", "demos_csv"), ("hdf5", "demos.h5")):
        paths[fmt] = save_demonstrations(demos, tmp / name, fmt)
    return paths


def test_the_task_file_needs_no_demonstrator_and_says_when_it_would(own) -> None:
    spec = load_task(own["task"])
    assert spec.demonstrator is None and spec.name == "my_assembly"
    with pytest.raises(TaskFileError, match=r"no \[demonstrator\] table.*--demos"):
        synthesize_demos(spec, np.random.default_rng(0))
    r = runner.invoke(app, ["learn", "--task-file", str(own["task"]), "--backend", "kinematic",
                            "--out", str(own["task"].parent / "nodemos")])
    assert r.exit_code == 2 and "--demos" in r.stderr and "[demonstrator]" in r.stderr
    assert not (own["task"].parent / "nodemos").exists()
    r = runner.invoke(app, ["bench", "--task", str(own["task"]), "--seeds", "1",
                            "--out", str(own["task"].parent / "nodemos_bench")])
    assert r.exit_code == 2 and "--demos" in r.stderr
    assert not (own["task"].parent / "nodemos_bench").exists()


def test_every_format_loads_the_same_arrays(own) -> None:
    ref = load_demonstrations(own["npz"])
    assert len(ref) == 30
    for fmt in ("csv", "hdf5"):
        got = load_demonstrations(own[fmt])
        assert len(got) == len(ref)
        for a, b in zip(ref, got, strict=True):
            assert a.time.tobytes() == b.time.tobytes() and a.poses.tobytes() == b.poses.tobytes()
    flips = sum(int(np.sum(np.abs(np.diff(d.poses[..., 3:], axis=0)).sum(-1) > 1)) for d in ref)
    assert flips > 30  # w >= 0 recordings: the quaternion sign flips often
    assert min(d.time[0] for d in ref) > 1e9  # wall-clock time stamps


def _learn(own: dict[str, Path], fmt: str, out: Path, *options: str) -> dict:
    r = runner.invoke(app, ["learn", "--task-file", str(own["task"]), "--demos", str(own[fmt]),
                            "--backend", "kinematic", "--out", str(out), "--no-figures", "--quiet",
                            *options])
    assert r.exit_code == 0, r.output
    return json.loads((out / "summary.json").read_text())


def test_learn_reaches_the_thresholds_on_own_data(own, tmp_path) -> None:
    s = _learn(own, "hdf5", tmp_path / "run", "--max-updates", "80")
    assert s["task"] == "my_assembly" and s["success"] and s["updates_to_threshold"] is not None
    assert s["warnings"] == []  # 8 s: slow enough for the Panda


def test_every_format_gives_bit_identical_outputs(own, tmp_path) -> None:
    for fmt in ("npz", "csv", "hdf5"):
        _learn(own, fmt, tmp_path / fmt, "--max-updates", "2", "--rollouts", "10")
    for name in ("policy.npz", "history.csv", "trajectory.npz", "demos.npz"):
        ref = (tmp_path / "npz" / name).read_bytes()
        assert all((tmp_path / f / name).read_bytes() == ref for f in ("csv", "hdf5")), name


def test_the_lfd_only_baseline_runs_on_own_demonstrations(own, tmp_path) -> None:
    out = tmp_path / "cond"
    r = runner.invoke(app, ["learn", "--task-file", str(own["task"]), "--demos", str(own["hdf5"]),
                            "--backend", "kinematic", "--method", "promp-condition",
                            "--out", str(out), "--no-figures", "--quiet"])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert (s["method"], s["updates"], s["rollouts"]) == ("promp-condition", 0, 1)
    demos = load_demonstrations(own["npz"])
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):  # as learn() computes it: bitwise the same
        cond = condition_on_task(ProMP.fit_poses(demos, basis=GaussianBasis(30)), load_task(own["task"]))
    with np.load(out / "policy.npz") as z:
        np.testing.assert_array_equal(z["mean"], cond.mean)
    # the conditioned mean passes through every target at its time (the backend's lag remains)
    run = load_run(out)
    for tp in run.skill.task.targets:
        pos, _ = skill_poses(run.skill, run.mean[None], np.array([tp.time]))
        assert np.linalg.norm(pos[0, 0, tp.arm] - tp.pos) < 1e-5


def test_bench_runs_every_method_on_the_given_demonstrations_and_records_them(own, tmp_path) -> None:
    cfg = BenchConfig(task=str(own["task"]), methods=("promp-condition", "dereps"), seeds=1,
                      max_updates=2, rollouts=10, workers=1, demos=str(own["csv"]))
    res = run_bench(cfg, tmp_path / "b", figures=False)
    demos = load_demonstrations(own["npz"])
    assert res["demos"] == {"path": str(own["csv"]), "sha256": demos_digest(demos)}
    assert res["task"] == "my_assembly" and res["task_file"] == str(own["task"])
    md = (tmp_path / "b" / "results.md").read_text()
    assert md.startswith("### my_assembly on kinematic") and "my.toml" not in md.splitlines()[0]
    assert str(own["csv"]) in md
    for method in ("promp-condition", "dereps"):
        run = res["methods"][method]["runs"][0]
        ref = learn(config_for_method(method, task=str(own["task"]), backend="kinematic",
                                      max_updates=2, rollouts=10, threads=1, demos=str(own["npz"])))
        assert run["metrics"] == pytest.approx(ref.metrics, rel=0, abs=0), method
    # other demonstrations are another benchmark: nothing is reused
    other = tmp_path / "other.npz"
    save_demonstrations(demos[:20], other)
    spec = BenchConfig(task=str(own["task"]), methods=("promp-condition",), seeds=1,
                       demos=str(other)).specs()[0]
    assert spec["demos_sha256"] == demos_digest(demos[:20]) != res["demos"]["sha256"]
