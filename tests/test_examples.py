"""Smoke runs of the example scripts: each runs to the end and does what it says."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _run(script: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run([sys.executable, str(EXAMPLES / script), *args], capture_output=True,
                          text=True, timeout=timeout, env=env, cwd=ROOT, check=False)


def test_every_example_is_smoke_run_here():
    tested = {"quickstart.py", "render_scene.py", "render_space.py", "grasp_search_space.py",
              "ros2_follow_joint_trajectory.py", "plot_frames.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_quickstart_runs_the_default_learner_and_meets_the_thresholds():
    from dereps.learn import LearnConfig

    cfg = LearnConfig.for_task("assembly", backend="kinematic")
    res = _run("quickstart.py", "--seed", "0")
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"method {cfg.method}: K = {cfg.rollouts}, eps = {cfg.kl_bound:g}" in res.stdout
    assert "thresholds met after" in res.stdout, res.stdout
    rewards = [float(line.split("reward of the mean")[1].split()[0])
               for line in res.stdout.splitlines() if "reward of the mean" in line]
    assert len(rewards) >= 2 and rewards[-1] > rewards[0]


def _image_is_a_scene(path: Path) -> None:
    import imageio.v3 as iio

    img = np.asarray(iio.imread(path))
    assert img.ndim == 3 and img.shape[0] >= 100 and img.shape[1] >= 100
    assert img[..., :3].std() > 10  # not blank, not uniform


@pytest.mark.mujoco
def test_render_scene_writes_a_picture(tmp_path):
    out = tmp_path / "scene.png"
    res = _run("render_scene.py", "--out", str(out), "--width", "320", "--height", "240")
    assert res.returncode == 0, res.stderr
    _image_is_a_scene(out)


@pytest.mark.mujoco
def test_render_space_writes_a_picture(tmp_path):
    out = tmp_path / "space.png"
    res = _run("render_space.py", "--out", str(out), "--width", "320", "--height", "240",
               timeout=600)
    assert res.returncode == 0, res.stderr
    _image_is_a_scene(out)


def test_the_grasp_is_learned_in_the_task_shaped_search_space_and_not_without_it():
    from dereps.learn import LearnConfig

    cfg = LearnConfig.for_task("grasp", backend="kinematic")  # the task file's, not the example's
    res = _run("grasp_search_space.py", "--seed", "0")
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"method {cfg.method}: K = {cfg.rollouts}, eps = {cfg.kl_bound:g}" in res.stdout
    assert "thresholds met after" in res.stdout, res.stdout
    plain = _run("grasp_search_space.py", "--updates", "10", "--seed", "0", "--no-space")
    assert plain.returncode == 1, plain.stderr
    assert "thresholds not met" in plain.stdout, plain.stdout


def test_ros2_follow_joint_trajectory_builds_the_goal_of_an_exported_arm(tmp_path):
    import json

    from dereps.export import export_run
    from dereps.learn import config_for_method, learn

    from .own_data import recordings, write_task

    task = write_task(tmp_path / "my.toml")
    learn(config_for_method("promp-condition", task=str(task), backend="kinematic"),
          tmp_path / "run", demos=recordings(tmp_path, n=10), figures=False)
    export_run(tmp_path / "run", tmp_path / "x", rate=50.0)
    res = _run("ros2_follow_joint_trajectory.py", str(tmp_path / "x" / "mean_arm1.json"),
               "--controller", "right_joint_trajectory_controller", "--print")
    assert res.returncode == 0, res.stderr
    goal = json.loads(res.stdout)
    assert set(goal) == {"trajectory", "path_tolerance", "goal_tolerance", "goal_time_tolerance"}
    traj = goal["trajectory"]
    assert traj == json.loads((tmp_path / "x" / "mean_arm1.json").read_text())
    assert traj["joint_names"] == [f"right_fr3_joint{j}" for j in range(1, 8)]
    assert traj["points"][-1]["velocities"] == [0.0] * 7
    assert "/right_joint_trajectory_controller/follow_joint_trajectory" in res.stderr


def test_plot_frames_draws_a_tasks_frames(tmp_path):
    out = tmp_path / "frames.png"
    res = _run("plot_frames.py", "--task", "space_assembly3", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert f"wrote {out}" in res.stdout
    _image_is_a_scene(out)
