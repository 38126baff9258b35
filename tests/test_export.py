"""Export: the learned skill as joint trajectories a ROS 2 controller accepts (per arm and
combined JointTrajectory JSON, CSV, a gripper timeline), at rest at both ends, from a home
posture, within the rig's joint limits (refused otherwise), replaying the run's commanded
TCP poses."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dereps.cli import app
from dereps.errors import ConfigError, JointLimitError, OutputDirError, UnknownNameError
from dereps.export import READY, export_run
from dereps.learn import config_for_method, learn
from dereps.robots.joint_trajectory import RestWarp
from dereps.rotations import quat_conjugate, quat_multiply
from dereps.run import load_run

from .own_data import T1, recordings, write_task

runner = CliRunner()
LEFT = [f"left_fr3_joint{j}" for j in range(1, 8)]
RIGHT = [f"right_fr3_joint{j}" for j in range(1, 8)]


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open() as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def _angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    w = np.abs(quat_multiply(quat_conjugate(qa), qb)[..., 0])
    return 2 * np.arccos(np.clip(w, -1, 1))


def _seconds(p: dict) -> float:
    return p["time_from_start"]["sec"] + 1e-9 * p["time_from_start"]["nanosec"]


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
def exported(own_run: Path, tmp_path_factory) -> Path:
    """The default export (1 kHz, franka_ros2 names, home = the rig's start posture)."""
    out = tmp_path_factory.mktemp("x") / "x"
    res = export_run(own_run, out)
    assert res.names == ("mean",) and res.violations == ()
    return out


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory) -> Path:
    """The user's task squeezed into a quarter of its duration: 4 x faster than the Panda can."""
    tmp = tmp_path_factory.mktemp("fast")
    text = write_task(tmp / "slow.toml").read_text()
    for old, new in (("duration = 8.0", "duration = 2.0"), ("time = 3.0", "time = 0.75"),
                     ("time = 7.0", "time = 1.75")):
        assert old in text
        text = text.replace(old, new)
    task = tmp / "fast.toml"
    task.write_text(text)
    out = tmp / "run"
    learn(config_for_method("promp-condition", task=str(task), backend="kinematic"), out,
          demos=recordings(tmp, n=10), figures=False)
    return out


def test_per_arm_and_combined_trajectories_hold_the_same_points(exported: Path) -> None:
    both = json.loads((exported / "mean.json").read_text())
    arms = [json.loads((exported / f"mean_arm{a}.json").read_text()) for a in range(2)]
    assert set(both) == {"header", "joint_names", "points"}
    assert both["joint_names"] == LEFT + RIGHT
    assert arms[0]["joint_names"] == LEFT and arms[1]["joint_names"] == RIGHT
    header, a = _read_csv(exported / "mean.csv")
    assert header[:2] == ["time", "skill_time"] and header[2] == "left_fr3_joint1_pos"
    assert len(both["points"]) == len(arms[0]["points"]) == len(arms[1]["points"]) == len(a)
    for i in (0, 1, len(a) // 2, len(a) - 1):
        p = both["points"][i]
        assert set(p) == {"positions", "velocities", "accelerations", "effort", "time_from_start"}
        for key in ("positions", "velocities", "accelerations"):
            assert p[key] == arms[0]["points"][i][key] + arms[1]["points"][i][key]
        assert p["positions"] == a[i, 2:16].tolist() and p["velocities"] == a[i, 16:30].tolist()
        tfs = p["time_from_start"]
        assert isinstance(tfs["sec"], int) and 0 <= tfs["nanosec"] < 10**9
        assert _seconds(p) == pytest.approx(a[i, 0], abs=1e-9)
        assert _seconds(arms[1]["points"][i]) == _seconds(p)
    np.testing.assert_allclose(np.diff(a[:, 0]), 1e-3, atol=1e-9)  # 1 kHz
    manifest = json.loads((exported / "export.json").read_text())
    assert manifest["joint_names"] == {"arm0": LEFT, "arm1": RIGHT}
    assert manifest["limits"]["name"] == "panda" and manifest["violations"] == []
    assert set(manifest["usage_max"]) == {"position", "velocity", "acceleration", "jerk"}
    assert all(0 < u["usage"] <= 1 for u in manifest["usage_max"].values())
    assert sorted(manifest["files"]) == sorted(p.name for p in exported.iterdir())
    assert (exported / "task.toml").read_bytes() == Path(manifest["task_source"]).read_bytes()


def test_joint_names_come_from_a_template(own_run: Path, tmp_path: Path) -> None:
    export_run(own_run, tmp_path / "c", rate=50.0, joint_names="{arm}/j{j}_{i}")
    names = json.loads((tmp_path / "c" / "mean_arm1.json").read_text())["joint_names"]
    assert names == [f"arm1/j{j}_1" for j in range(1, 8)]
    r = runner.invoke(app, ["export", str(own_run), "--out", str(tmp_path / "p"), "--rate", "50",
                            "--joint-names", "panda"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "p" / "mean.json").read_text())["joint_names"][7] == "arm1_panda_joint1"
    with pytest.raises(UnknownNameError, match="franka_ros2, panda"):
        export_run(own_run, tmp_path / "u", joint_names="ur5")
    for bad in ("{arm}_joint", "{side}_joint{j}", "fr3_joint{j}"):  # no {j}, unknown, not unique
        with pytest.raises(ConfigError):
            export_run(own_run, tmp_path / "u", joint_names=bad)
    assert not (tmp_path / "u").exists()


def test_the_skill_starts_and_ends_at_rest_on_its_own_path(own_run: Path, exported: Path) -> None:
    _, a = _read_csv(exported / "mean.csv")
    t, s = a[:, 0], a[:, 1]
    run = load_run(own_run)
    rig = run.skill.backend.rig
    manifest = json.loads((exported / "export.json").read_text())
    T_home, ramp = manifest["home"]["duration_s"]["mean"], manifest["rest_ramp_s"]
    assert ramp == 0.4 and t[-1] == pytest.approx(T_home + 8.0 + ramp, abs=1e-9)
    msg = json.loads((exported / "mean.json").read_text())
    for p in (msg["points"][0], msg["points"][-1]):
        assert all(v == 0.0 for v in p["velocities"] + p["accelerations"])
    # the skill part follows the skill's clock through the warp
    part = t >= T_home - 1e-9
    warp = RestWarp(8.0, ramp)
    np.testing.assert_allclose(s[part], warp(t[part] - T_home)[0], rtol=0, atol=1e-12)
    assert s[part][0] == 0.0 and s[-1] == pytest.approx(8.0, abs=1e-12)
    # replay: joints at the skill times of the run's command grid are the backends' joint
    # command there (their IK), and reach the commanded TCP poses as closely as it does
    q = a[:, 2:16].reshape(len(t), 2, 7)[part]
    with np.load(own_run / "trajectory.npz") as z:
        tc, cpos, cquat = z["time"], z["command_pos"], z["command_quat"]
    tq = np.interp(tc, s[part], t[part])
    qi = np.stack([np.stack([np.interp(tq, t[part], q[:, arm, j]) for j in range(7)], -1)
                   for arm in range(2)], 1)
    ik = rig.ik_trajectory(cpos[None], cquat[None])
    assert np.max(np.abs(qi - ik.q[0])) < 1e-5  # rad (linear interpolation at 1 kHz)
    pos, quat = rig.fk(qi)
    assert np.max(np.linalg.norm(pos - cpos, axis=-1)) < np.max(ik.pos_error) + 1e-5  # m
    assert np.max(_angle(quat, cquat)) < np.max(ik.rot_error) + 1e-4  # rad
    assert np.max(ik.pos_error) < 1e-3
    # velocities are those of the positions (central differences at 1 kHz)
    qd = a[:, 16:30]
    fd = (a[2:, 2:16] - a[:-2, 2:16]) / 2e-3
    assert np.max(np.abs(qd[1:-1] - fd)) < 2e-3  # rad/s
    # the TCP file holds the poses the joints reach
    _, tcp = _read_csv(exported / "mean_tcp.csv")
    np.testing.assert_allclose(tcp[-1, 1:].reshape(2, 7)[:, :3], cpos[-1], atol=5e-5)


def test_the_home_segment_is_a_minimal_move_at_rest_within_the_limits(own_run: Path,
                                                                    tmp_path: Path) -> None:
    run = load_run(own_run)
    lim = run.skill.backend.rig.limits
    home = READY + np.array([0.4, -0.2, 0.3, 0.25, -0.3, 0.2, -0.5])
    rate = 500.0
    res = export_run(own_run, tmp_path / "h", rate=rate, home=",".join(repr(float(x)) for x in home))
    assert res.violations == ()
    _, a = _read_csv(tmp_path / "h" / "mean.csv")
    T_home = res.home_duration[0]
    n = int(round(T_home * rate))
    q = a[:, 2:16].reshape(-1, 2, 7)
    qd, qdd = a[:, 16:30], a[:, 30:44]
    np.testing.assert_array_equal(q[0], np.stack([home, home]))
    assert np.all(qd[0] == 0) and np.all(qdd[0] == 0)
    assert np.all(qd[n] == 0) and np.all(qdd[n] == 0) and a[n, 1] == 0.0 and a[n + 1, 1] > 0
    # the skill's start posture, reached at rest: the default export starts there
    d = np.abs(q[n] - home)
    T_min = np.max(np.maximum.reduce([1.875 * d / (0.9 * lim.qd_max),
                                      np.sqrt(5.7735 * d / (0.9 * lim.qdd_max)),
                                      np.cbrt(60 * d / (0.9 * lim.qddd_max))]))
    assert T_home - 1 / rate < T_min <= T_home + 1e-12  # minimal to one sample
    assert np.all(np.abs(qd[:n].reshape(-1, 2, 7)) <= 0.9 * lim.qd_max + 1e-9)
    assert np.all(np.abs(qdd[:n].reshape(-1, 2, 7)) <= 0.9 * lim.qdd_max + 1e-9)
    assert lim.contains(q[:n])
    # "ready" is this rig's start posture: the same (short) segment as the default
    ready = export_run(own_run, tmp_path / "r", rate=rate, home="ready")
    default = export_run(own_run, tmp_path / "d", rate=rate)
    assert ready.home_duration == default.home_duration
    assert 0 < default.home_duration[0] < T_home
    with pytest.raises(ConfigError, match="home"):
        export_run(own_run, tmp_path / "b", home="1, 2, 3")


def test_the_gripper_timeline_opens_then_grasps_at_the_exported_grasp_times(
        own_run: Path, exported: Path) -> None:
    tl = json.loads((exported / "mean_gripper.json").read_text())
    manifest = json.loads((exported / "export.json").read_text())
    T_home = manifest["home"]["duration_s"]["mean"]
    _, a = _read_csv(exported / "mean.csv")
    for arm in ("arm0", "arm1"):
        opened, grasp = tl["arms"][arm]["events"]
        assert opened == {"time_from_start": 0.0, "action": "move", "width": 0.08, "speed": 0.1}
        assert grasp["action"] == "grasp" and grasp["force"] == 60.0
        # the grasp time through the home offset and the warp (mid-skill: a lag of ramp / 2)
        assert grasp["time_from_start"] == pytest.approx(T_home + T1 + 0.2, abs=1e-9)
        i = int(np.argmin(np.abs(a[:, 0] - grasp["time_from_start"])))
        assert a[i, 1] == pytest.approx(T1, abs=1e-9)
    # the groove's back wall is 4 cm across the fingers; the protrusion's body 4 cm too
    assert tl["arms"]["arm0"]["events"][1]["width"] == pytest.approx(0.04, abs=1e-3)
    assert tl["arms"]["arm0"]["events"][1]["epsilon"] == {"inner": 0.005, "outer": 0.005}


def test_overwrite_replaces_only_the_files_of_the_previous_export(own_run: Path,
                                                                tmp_path: Path) -> None:
    out = tmp_path / "x"
    export_run(own_run, out, rate=50.0, samples=1, ignore_limits=True)
    assert (out / "sample_000_arm1.json").exists()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputDirError, match="--overwrite"):
        export_run(own_run, out, rate=50.0)
    export_run(own_run, out, rate=50.0, overwrite=True)
    assert (out / "notes.txt").read_text() == "mine"
    assert not (out / "sample_000.csv").exists() and not (out / "sample_000_arm1.json").exists()
    listed = json.loads((out / "export.json").read_text())["files"]
    assert sorted(listed + ["notes.txt"]) == sorted(p.name for p in out.iterdir())
    r = runner.invoke(app, ["export", str(own_run), "--out", str(out), "--rate", "50", "--overwrite"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["export", str(own_run), "--out", str(out), "--force"])
    assert r.exit_code == 2 and r.stderr.count("\n") == 1
    assert "--overwrite" in r.stderr and "--ignore-limits" in r.stderr
    assert "--force" not in runner.invoke(app, ["export", "--help"]).output


def test_samples_are_seeded_draws_of_the_final_distribution(own_run: Path, tmp_path: Path) -> None:
    r1 = export_run(own_run, tmp_path / "a", rate=100.0, samples=2, seed=7, ignore_limits=True)
    export_run(own_run, tmp_path / "b", rate=100.0, samples=2, seed=7, ignore_limits=True)
    assert r1.names == ("mean", "sample_000", "sample_001")
    for n in r1.names:
        assert (tmp_path / "a" / f"{n}.csv").read_bytes() == (tmp_path / "b" / f"{n}.csv").read_bytes()
    assert (tmp_path / "a" / "sample_000.csv").read_bytes() != (tmp_path / "a" / "mean.csv").read_bytes()


def test_a_skill_too_fast_for_the_robot_is_refused_unless_limits_are_ignored(
        fast_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "x"
    with pytest.raises(JointLimitError) as info:
        export_run(fast_run, out, rate=250.0)
    msg = str(info.value)
    first = msg.split("cannot be run as exported: ")[1].split(";")[0]
    assert first.startswith("mean: ") and ("left_fr3_joint" in first or "right_fr3_joint" in first)
    assert " at t = " in first and "(limit " in first
    value = float(first.split(" rad")[0].split()[-1])
    limit = float(first.split("(limit ")[1].split()[0].lstrip("+-"))
    assert abs(value) > limit
    assert "--ignore-limits" in msg and not out.exists()
    r = runner.invoke(app, ["export", str(fast_run), "--out", str(out), "--rate", "250"])
    assert r.exit_code == 2 and r.stderr.count("\n") == 1 and "_fr3_joint" in r.stderr
    assert not out.exists()
    r = runner.invoke(app, ["export", str(fast_run), "--out", str(out), "--rate", "250",
                            "--ignore-limits"])
    assert r.exit_code == 0, r.output
    assert "warning: exported despite: mean: " in r.stderr
    manifest = json.loads((out / "export.json").read_text())
    assert manifest["violations"] and first in manifest["violations"]
    assert max(u["usage"] for u in manifest["usage_max"].values()) > 1
