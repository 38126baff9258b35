"""Export of a mixed rig (a Panda and a UR5e): each arm under its model's own joint names,
with its own number of joints, checked against its own limits."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from dereps.errors import BackendError, ConfigError, JointLimitError  # noqa: E402
from dereps.export import READY, export_run, parse_home  # noqa: E402
from dereps.learn import LearnConfig, learn  # noqa: E402
from dereps.robots.arms import builtin_arm  # noqa: E402

UR_NAMES = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
            "wrist_2_joint", "wrist_3_joint"]
LEFT = [f"left_fr3_joint{j}" for j in range(1, 8)]
RIGHT = [f"right_{n}" for n in UR_NAMES]


@pytest.fixture(scope="module")
def ur5e():
    try:
        return builtin_arm("ur5e")
    except BackendError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def mixed_run(ur5e, tmp_path_factory) -> Path:
    """The built-in mixed assembly learned on the kinematic backend (the task's defaults)."""
    out = tmp_path_factory.mktemp("mixed") / "run"
    res = learn(LearnConfig.for_task("assembly_ur5e", backend="kinematic", seed=100), out,
                figures=False)
    assert res.success
    return out


@pytest.fixture(scope="module")
def exported(mixed_run: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("x") / "x"
    res = export_run(mixed_run, out)
    assert res.violations == ()
    return out


def test_each_arm_is_exported_under_its_models_joint_names(exported: Path) -> None:
    manifest = json.loads((exported / "export.json").read_text())
    assert manifest["joint_names"] == {"arm0": LEFT, "arm1": RIGHT}
    assert manifest["arm_models"] == {"arm0": "panda", "arm1": "ur5e"}
    both = json.loads((exported / "mean.json").read_text())
    arm0 = json.loads((exported / "mean_arm0.json").read_text())
    arm1 = json.loads((exported / "mean_arm1.json").read_text())
    assert both["joint_names"] == LEFT + RIGHT
    assert arm0["joint_names"] == LEFT and arm1["joint_names"] == RIGHT
    for i in (0, len(both["points"]) // 2, -1):
        p, p0, p1 = both["points"][i], arm0["points"][i], arm1["points"][i]
        assert len(p["positions"]) == 13 and len(p0["positions"]) == 7 and len(p1["positions"]) == 6
        assert p["positions"] == p0["positions"] + p1["positions"]
        assert all(np.isfinite(p["positions"] + p["velocities"] + p["accelerations"]))
    # the combined CSV: 13 joints, no padding
    with (exported / "mean.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0][:3] == ["time", "skill_time", "left_fr3_joint1_pos"]
    assert rows[0][9] == "right_shoulder_pan_joint_pos" and len(rows[0]) == 2 + 3 * 13
    assert all(np.isfinite(np.array(rows[1:], dtype=float)).all(axis=1))
    # the start: the rig's own start postures, at rest
    first = arm1["points"][0]
    np.testing.assert_allclose(first["positions"], [0.0, -np.pi / 2, np.pi / 2, -np.pi / 2,
                                                    -np.pi / 2, 0.0], atol=1e-9)
    assert first["velocities"] == [0.0] * 6


def test_each_arm_is_checked_against_its_own_limits(exported: Path, ur5e) -> None:
    manifest = json.loads((exported / "export.json").read_text())
    assert manifest["limits"] is None  # no one set for both arms
    lim = manifest["arm_limits"]
    assert lim["arm0"]["name"] == "panda" and lim["arm1"]["name"] == "ur5e"
    assert lim["arm1"]["qdd_max"] == ur5e.limits.qdd_max.tolist()
    arm1 = json.loads((exported / "mean_arm1.json").read_text())
    q = np.array([p["positions"] for p in arm1["points"]])
    acc = np.array([p["accelerations"] for p in arm1["points"]])
    assert np.all(q >= ur5e.limits.q_min) and np.all(q <= ur5e.limits.q_max)
    assert np.all(np.abs(acc) <= ur5e.limits.qdd_max * (1 + 1e-9))
    assert all(0 < u["usage"] <= 1 for u in manifest["usage_max"].values())


def test_a_ur5e_beyond_its_own_limits_is_refused(ur5e, tmp_path: Path) -> None:
    """The same skill, with the UR5e's acceleration limit below what it uses: refused, naming it."""
    from importlib import resources

    text = resources.files("dereps.tasks").joinpath("assembly_ur5e.toml").read_text()
    slow = text.replace('tcp_offset = { pos = [0.0, 0.0, 0.15], quat = [0.0, 0.0, 0.0, 1.0] }',
                        'tcp_offset = { pos = [0.0, 0.0, 0.15], quat = [0.0, 0.0, 0.0, 1.0] }\n'
                        'limits = { qdd_max = 1.0 }')
    assert slow != text
    path = tmp_path / "slow_ur5e.toml"
    path.write_text(slow)
    out = tmp_path / "run"
    learn(LearnConfig.for_task(str(path), method="promp-condition", backend="kinematic", seed=1),
          out, figures=False)
    with pytest.raises(JointLimitError, match=r"right_\w+_joint acceleration .* \(limit \+-1 rad/s\^2\)"):
        export_run(out, tmp_path / "x")
    res = export_run(out, tmp_path / "y", ignore_limits=True)
    assert res.violations and all("right_" in v for v in res.violations if "acceleration" in v)
    assert not any("left_" in v and "acceleration" in v for v in res.violations)


def test_the_home_posture_of_a_mixed_rig() -> None:
    q_init = np.full((2, 7), np.nan)
    q_init[0] = 0.1
    q_init[1, :6] = 0.2
    counts, pandas = (7, 6), (True, False)
    ready = parse_home("ready", q_init, counts, pandas)
    np.testing.assert_array_equal(ready[0], READY)  # Franka's ready pose for the Panda
    np.testing.assert_array_equal(ready[1, :6], 0.2)  # the UR5e has none: its start posture
    assert np.isnan(ready[1, 6])
    given = parse_home(",".join(str(x) for x in range(13)), q_init, counts, pandas)
    np.testing.assert_array_equal(given[0], np.arange(7))
    np.testing.assert_array_equal(given[1, :6], np.arange(7, 13))
    with pytest.raises(ConfigError, match=r"13 \(one posture per arm: 7, 6 joints\)"):
        parse_home("0, 0, 0, 0, 0, 0, 0", q_init, counts, pandas)
    # a rig of Pandas: as before
    np.testing.assert_array_equal(parse_home("ready", np.zeros((2, 7))), np.tile(READY, (2, 1)))
    with pytest.raises(ConfigError, match=r"7 \(or 14, one posture per arm\)"):
        parse_home("1, 2", np.zeros((2, 7)))


def test_the_mixed_export_replays_on_mujoco_with_each_arms_joints(exported: Path) -> None:
    """``dereps replay`` of a mixed export: each arm's own joint count, NaN padding, the run's grips.

    The skill was learned on the kinematic backend, so MuJoCo's contacts need
    not meet the thresholds; what must hold is the plumbing: the UR5e's 6
    joints replayed as exported (the padding column NaN) and both grippers
    reaching their parts.
    """
    from dereps.replay import replay_export

    rep = replay_export(exported)
    assert rep.joint_pos.shape[1:] == (2, 7)
    assert np.all(np.isnan(rep.joint_pos[:, 1, 6])) and np.all(np.isfinite(rep.joint_pos[:, 0]))
    assert np.all(np.isfinite(rep.joint_pos[:, 1, :6]))
    assert rep.failure == ""
    # both TCPs reach their grasp points within the grasps' 20 mm tolerance (MuJoCo's servo
    # lag and the fingers' contact with the part make it a few mm, not the kinematic 0)
    assert rep.metrics["grip_error_arm0_m"] < 0.02 and rep.metrics["grip_error_arm1_m"] < 0.02
    assert np.all(np.isnan(rep.rollout.joint_pos[0, :, 1, 6]))
