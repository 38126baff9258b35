"""Replay: an export's own joint trajectories and gripper timeline, run on MuJoCo, give the
run's own MuJoCo rollout (same task, same joints) and its metrics."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("mujoco")

from dereps.cli import app  # noqa: E402
from dereps.errors import DerepsWarning, UnknownNameError  # noqa: E402
from dereps.export import export_run  # noqa: E402
from dereps.learn import config_for_method, learn  # noqa: E402
from dereps.replay import replay_export  # noqa: E402
from dereps.run import load_run  # noqa: E402

pytestmark = pytest.mark.mujoco
runner = CliRunner()


@pytest.fixture(scope="module")
def mujoco_export(tmp_path_factory) -> tuple[Path, Path]:
    """The LfD baseline on the built-in assembly on MuJoCo, exported at 250 Hz from "ready"."""
    tmp = tmp_path_factory.mktemp("replay")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DerepsWarning)
        learn(config_for_method("promp-condition", backend="mujoco", n_demos=10, threads=1),
              tmp / "run", figures=False)
    # this skill uses a little more than the Panda's joint 2 acceleration (as its own
    # rollouts' joint_accel_usage says): exported anyway, the replay scores it
    export_run(tmp / "run", tmp / "x", rate=250.0, home="ready", ignore_limits=True)
    return tmp / "run", tmp / "x"


def test_replaying_the_export_reproduces_the_runs_own_rollout(mujoco_export) -> None:
    run_dir, export_dir = mujoco_export
    res = replay_export(export_dir)
    run = load_run(run_dir)
    ev, ro = run.skill.evaluate(run.mean[None])
    run.skill.backend.close()
    # the grippers close when the task's grasps say (mapped back from the exported clock)
    assert res.grip_close == pytest.approx({g.arm: g.time for g in run.skill.task.scene.grasps},
                                           abs=1e-9)
    # the same joints on the task's grid (the spline through the 250 Hz points)
    assert np.max(np.abs(res.joint_pos - ro.info["joint_target"][0])) < 1e-5  # rad
    mine = ev.sample(0)
    assert set(res.metrics) == set(mine)
    for k, v in mine.items():  # measured: <= 5e-9 m, <= 5e-7 of a limit's usage
        assert res.metrics[k] == pytest.approx(v, abs=1e-6, rel=1e-5), k
    assert res.success == bool(ev.success[0]) and res.failure == ""
    assert res.passed == {k: bool(mine[k] <= th) for k, th in res.thresholds.items()}
    with pytest.raises(UnknownNameError, match="mean"):
        replay_export(export_dir, "sample_000")


def test_the_replay_command_prints_the_metrics_against_the_thresholds(mujoco_export) -> None:
    _, export_dir = mujoco_export
    r = runner.invoke(app, ["replay", str(export_dir)])
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert lines[0].startswith(f"replay of {export_dir}/mean on MuJoCo, task assembly")
    judged = [line.split() for line in lines[2:] if line.split()[-1:] in (["yes"], ["NO"])]
    assert sorted(w[0] for w in judged) == sorted(replay_export(export_dir).thresholds)
    assert all(len(w) == 4 for w in judged)  # metric, value, threshold, pass
    assert lines[-1] == "meets the task's thresholds" or lines[-1].startswith(
        "does not meet the task's thresholds: ")
    r = runner.invoke(app, ["replay", str(export_dir / "nothing")])
    assert r.exit_code == 2 and "export.json" in r.stderr


def test_a_floating_rigs_export_holds_the_mujoco_backends_own_joint_command(tmp_path) -> None:
    """space_assembly3 (free-floating, reaction lead): the export takes the joints from
    MujocoBackend.joint_command (whose IK leads the base's reaction), not from the plain
    IK of the kinematic rig it loads the run with; export.json names the run's backend."""
    import json

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DerepsWarning)
        learn(config_for_method("promp-condition", task="space_assembly3", backend="mujoco",
                                n_demos=10, threads=1), tmp_path / "run", figures=False)
    export_run(tmp_path / "run", tmp_path / "x", rate=250.0, ignore_limits=True)
    manifest = json.loads((tmp_path / "x" / "export.json").read_text())
    assert manifest["backend"] == "mujoco" and "joint_command" in manifest["joint_source"]
    run = load_run(tmp_path / "run")
    q, _, _, _ = run.skill.backend.joint_command(run.skill.command(run.mean[None]))
    run.skill.backend.close()
    res = replay_export(tmp_path / "x")
    assert np.max(np.abs(res.joint_pos - q[0])) < 1e-5  # rad: the backend's joints
