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
    tested = {"quickstart.py", "render_scene.py", "render_space.py", "grasp_search_space.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_quickstart_improves_the_reward_of_the_mean():
    res = _run("quickstart.py", "--updates", "4", "--seed", "1")
    assert res.returncode == 0, res.stderr
    rewards = [float(line.split("reward of the mean")[1].split()[0])
               for line in res.stdout.splitlines() if "reward of the mean" in line]
    assert len(rewards) >= 2
    assert max(rewards[1:]) > rewards[0]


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
    res = _run("grasp_search_space.py", "--updates", "30", "--seed", "0")
    assert res.returncode == 0, res.stderr
    assert "thresholds met after" in res.stdout, res.stdout
    plain = _run("grasp_search_space.py", "--updates", "10", "--seed", "0", "--no-space")
    assert plain.returncode == 0, plain.stderr
    assert "thresholds not met" in plain.stdout, plain.stdout
