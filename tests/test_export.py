"""Export: the learned skill as joint trajectories (CSV, ROS 2 JointTrajectory JSON, TCP
poses) that replay the run's commanded TCP poses, refused when they break the Panda's
limits; and the joint speed warnings of a run."""

from __future__ import annotations

import csv
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dereps.cli import app
from dereps.errors import DerepsWarning, JointLimitError, OutputDirError
from dereps.export import export_run
from dereps.feasibility import speed_warnings, uniform_times
from dereps.learn import LearnConfig, build_skill, config_for_method, learn
from dereps.robots.panda import QD_MAX
from dereps.rotations import quat_conjugate, quat_multiply
from dereps.run import load_run

from .own_data import recordings, write_task

runner = CliRunner()


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open() as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def _angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    w = np.abs(quat_multiply(quat_conjugate(qa), qb)[..., 0])
    return 2 * np.arccos(np.clip(w, -1, 1))


@pytest.fixture(scope="module")
def own_run(tmp_path_factory) -> Path:
    """A few updates of dereps on the user's own (slow enough) task."""
    tmp = tmp_path_factory.mktemp("export")
    demos = recordings(tmp, n=10)
    task = write_task(tmp / "my.toml")
    out = tmp / "run"
    learn(config_for_method("dereps", task=str(task), backend="kinematic", max_updates=3,
                            rollouts=10), out, demos=demos, figures=False)
    return out


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory) -> Path:
    """The LfD-only baseline on the built-in assembly (4 s: too fast for the wrists)."""
    out = tmp_path_factory.mktemp("fast") / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DerepsWarning)
        learn(config_for_method("promp-condition", backend="kinematic", n_demos=10), out,
              figures=False)
    return out


def test_exported_joints_replay_the_commanded_tcp_poses(own_run: Path, tmp_path: Path) -> None:
    res = export_run(own_run, tmp_path / "x")
    assert res.names == ("mean",) and res.violations == ()
    header, a = _read_csv(tmp_path / "x" / "mean.csv")
    t = a[:, 0]
    np.testing.assert_allclose(np.diff(t), 1e-3, atol=1e-12)  # 1 kHz
    run = load_run(own_run)
    rig = run.skill.backend.rig
    A = rig.n_arms
    assert header[1:8] == [f"arm0_panda_joint{j}_pos" for j in range(1, 8)]
    q = a[:, 1:1 + 7 * A].reshape(len(t), A, 7)
    with np.load(own_run / "trajectory.npz") as z:
        tc, cpos, cquat = z["time"], z["command_pos"], z["command_quat"]
    # replay: joints interpolated onto the run's command grid, through the forward kinematics
    qi = np.stack([[np.interp(tc, t, q[:, arm, j]) for j in range(7)] for arm in range(A)])
    pos, quat = rig.fk(np.moveaxis(qi, -1, 0))
    assert np.max(np.linalg.norm(pos - cpos, axis=-1)) < 5e-5  # m
    assert np.max(_angle(quat, cquat)) < 5e-4  # rad
    # velocities and accelerations are those of the positions, within the limits
    qd = a[:, 1 + 7 * A:1 + 14 * A].reshape(len(t), A, 7)
    np.testing.assert_allclose(qd[1:-1], (q[2:] - q[:-2]) / 2e-3, rtol=0, atol=1e-9)
    assert np.all(np.abs(qd) <= QD_MAX)
    # the TCP file holds the commanded poses at the export's times
    _, tcp = _read_csv(tmp_path / "x" / "mean_tcp.csv")
    np.testing.assert_allclose(tcp[[0, -1], 1:].reshape(2, A, 7)[..., :3], cpos[[0, -1]], atol=1e-12)


def test_the_json_is_a_ros2_joint_trajectory_of_the_same_points(own_run: Path, tmp_path: Path) -> None:
    export_run(own_run, tmp_path / "x", rate=250.0)
    msg = json.loads((tmp_path / "x" / "mean.json").read_text())
    assert set(msg) == {"header", "joint_names", "points"}
    assert msg["joint_names"] == [f"arm{a}_panda_joint{j}" for a in range(2) for j in range(1, 8)]
    _, a = _read_csv(tmp_path / "x" / "mean.csv")
    assert len(msg["points"]) == len(a) == uniform_times(8.0, 250.0).size
    for i in (0, 1, len(a) // 2, len(a) - 1):
        p = msg["points"][i]
        assert set(p) == {"positions", "velocities", "accelerations", "effort", "time_from_start"}
        assert p["positions"] == a[i, 1:15].tolist() and p["velocities"] == a[i, 15:29].tolist()
        tfs = p["time_from_start"]
        assert isinstance(tfs["sec"], int) and 0 <= tfs["nanosec"] < 10**9
        assert tfs["sec"] + tfs["nanosec"] * 1e-9 == pytest.approx(a[i, 0], abs=1e-9)
    manifest = json.loads((tmp_path / "x" / "export.json").read_text())
    assert manifest["rate_hz"] == 250.0 and manifest["trajectories"] == ["mean"]


def test_samples_are_seeded_draws_of_the_final_distribution(own_run: Path, tmp_path: Path) -> None:
    r1 = export_run(own_run, tmp_path / "a", rate=100.0, samples=2, seed=7, force=True)
    export_run(own_run, tmp_path / "b", rate=100.0, samples=2, seed=7, force=True)
    assert r1.names == ("mean", "sample_000", "sample_001")
    for n in r1.names:
        assert (tmp_path / "a" / f"{n}.csv").read_bytes() == (tmp_path / "b" / f"{n}.csv").read_bytes()
    assert (tmp_path / "a" / "sample_000.csv").read_bytes() != (tmp_path / "a" / "mean.csv").read_bytes()


def test_a_skill_too_fast_for_the_robot_is_refused_unless_forced(fast_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "x"
    with pytest.raises(JointLimitError) as info:
        export_run(fast_run, out, rate=250.0)
    msg = str(info.value)
    assert "mean: arm0_panda_joint7 velocity" in msg and "(limit +-2.61 rad/s)" in msg
    assert " at t = " in msg and "--force" in msg and not out.exists()
    r = runner.invoke(app, ["export", str(fast_run), "--out", str(out), "--rate", "250"])
    assert r.exit_code == 2 and r.stderr.count("\n") == 1 and "arm0_panda_joint7" in r.stderr
    r = runner.invoke(app, ["export", str(fast_run), "--out", str(out), "--rate", "250", "--force"])
    assert r.exit_code == 0, r.output
    assert "warning: exported despite: mean: arm0_panda_joint7 velocity" in r.stderr
    manifest = json.loads((out / "export.json").read_text())
    assert any("arm0_panda_joint7 velocity" in v for v in manifest["violations"])
    with pytest.raises(OutputDirError, match="already holds files"):
        export_run(fast_run, out, rate=250.0)


def test_speed_warnings_name_joint_speed_and_limit(tmp_path: Path) -> None:
    skill, promp, _, _ = build_skill(LearnConfig(backend="kinematic", n_demos=10))
    notes = speed_warnings(skill, promp)
    assert len(notes) == 2
    assert notes[0].startswith("the demonstrations' mean is too fast for the robot: ")
    assert notes[1].startswith("the skill conditioned on the targets is too fast")
    assert "arm0_panda_joint7" in notes[0] and "(limit 2.61 rad/s)" in notes[0]
    speed = float(notes[0].split("arm0_panda_joint7 ")[1].split(" rad/s")[0])
    assert speed > QD_MAX[6]
    # the user's 8 s task is slow enough; learn() warns (and records) only when needed
    task = write_task(tmp_path / "my.toml")
    demos = recordings(tmp_path, n=10)
    skill, promp, _, _ = build_skill(LearnConfig(task=str(task), backend="kinematic"), demos)
    assert speed_warnings(skill, promp) == []
    with pytest.warns(DerepsWarning, match="too fast for the robot"):
        res = learn(config_for_method("promp-condition", backend="kinematic", n_demos=10))
    assert len(res.warnings) == 2
    r = runner.invoke(app, ["learn", "--backend", "kinematic", "--method", "promp-condition",
                            "--n-demos", "10", "--out", str(tmp_path / "cli"), "--no-figures",
                            "--quiet"])
    assert r.exit_code == 0
    assert r.stderr.splitlines()[0].startswith("warning: the demonstrations' mean is too fast")
