"""Task files: built-ins load; every malformed key gives a TaskFileError naming it."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

import pytest

from dereps.errors import DerepsError, TaskFileError, UnknownNameError
from dereps.tasks.reward import check_thresholds
from dereps.tasks.spec import builtin_tasks, load_task, parse_task


def _builtin(name: str) -> dict:
    return tomllib.loads(resources.files("dereps.tasks").joinpath(f"{name}.toml").read_text())


@pytest.mark.parametrize("name", ["assembly", "grasp"])
def test_builtin_tasks_load(name: str) -> None:
    assert name in builtin_tasks()
    t = load_task(name)
    check_thresholds(t)
    assert t.n_arms == 2
    assert t.time[0] == 0.0 and t.time[-1] == pytest.approx(t.duration)
    assert len(t.demonstrator.keys) >= 2


def test_user_file_roundtrip(tmp_path: Path) -> None:
    src = resources.files("dereps.tasks").joinpath("assembly.toml").read_text()
    p = tmp_path / "mine.toml"
    p.write_text(src.replace('name = "assembly"', 'name = "mine"', 1))
    assert load_task(p).name == "mine"


def test_unknown_task_lists_valid() -> None:
    with pytest.raises(UnknownNameError, match="assembly"):
        load_task("no-such-task")


def _mutate(data: dict, path: str, value: object) -> dict:
    node = data
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node[k]
    last = keys[-1]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return data


CASES = [
    ("task.colour", "red", "task.colour"),                  # unknown key
    ("task.duration", KeyError, "task.duration"),           # missing key
    ("task.duration", "long", "task.duration"),             # wrong type
    ("task.duration", -1.0, "task.duration"),               # out of range
    ("task.kind", "juggle", "valid values are"),            # bad choice
    ("grasps.0.tolerance", -0.01, "tolerance"),             # negative tolerance
    ("grasps.0.object", "teapot", "valid objects"),
    ("grasps.0.arm", 5, "arm 5"),
    ("targets.0.arm", 3, "targets[0].arm"),
    ("targets.0.pos", [0.1, 0.2], "shape"),
    ("objects.0.mass", 0.0, "objects[0].mass"),
    ("thresholds.dock_error_m", -1e-3, "thresholds.dock_error_m"),
    ("rig.layout", "octopus", "rig.layout"),
    ("rig.n_arms", 3, "dual_panda"),
    ("reward.form", "eq33", "valid values are: parts, eq34"),  # a grasp form on an assembly
    ("reward.part_pos_weight", -1.0, "reward.part_pos_weight"),
    ("learn.kl_bonud", 0.5, "valid keys are: method"),       # unknown [learn] key
    ("learn.kl_bound", "big", "learn.kl_bound"),
    ("learn.expand", 1, "learn.expand"),
    ("learn.max_updates", 2.5, "learn.max_updates"),
]


@pytest.mark.parametrize(("path", "value", "match"), CASES)
def test_bad_values_name_the_key(path: str, value: object, match: str) -> None:
    data = _mutate(_builtin("assembly"), path, value)
    with pytest.raises(TaskFileError, match=match.replace("[", r"\[").replace("]", r"\]")):
        parse_task(data, "assembly.toml")


def test_key_times_must_increase() -> None:
    data = _builtin("assembly")
    data["demonstrator"]["keys"][2]["time"] = 0.5
    with pytest.raises(TaskFileError, match="strictly increasing"):
        parse_task(data)


def test_attitude_interval_ordered() -> None:
    data = _builtin("grasp")
    data["attitude"]["end"] = 1.0
    with pytest.raises(TaskFileError, match="attitude.end"):
        parse_task(data)


def test_threshold_must_name_a_metric() -> None:
    data = _builtin("assembly")
    data["thresholds"]["speed_m"] = 1.0
    with pytest.raises(TaskFileError, match="speed_m"):
        check_thresholds(parse_task(data))


def test_invalid_toml(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[task\nname=")
    with pytest.raises(TaskFileError, match="not valid TOML"):
        load_task(p)
    p.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(DerepsError):
        load_task(p)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(TaskFileError, match="does not exist"):
        load_task(tmp_path / "nope.toml")


def test_carry_must_start_before_the_last_key() -> None:
    data = _builtin("grasp")
    assert parse_task(data).demonstrator.config.carry_from == 1.6
    data["demonstrator"]["carry_from"] = 3.9
    with pytest.raises(TaskFileError, match=r"demonstrator.carry_from = 3.9 s: must be at or before a key time"):
        parse_task(data)
    data["demonstrator"]["carry_from"] = "soon"
    with pytest.raises(TaskFileError, match="demonstrator.carry_from must be a number"):
        parse_task(data)


def test_reward_supremum_of_each_kind() -> None:
    assert load_task("assembly").reward_supremum == 0.0  # Eq. 34: minus a cost
    assert load_task("grasp").reward_supremum == 1.0  # Eq. 33: exp(-cost)


def test_builtin_assembly_tasks_threshold_the_parts_relative_pose() -> None:
    for name in ("assembly", "space_assembly3"):
        t = load_task(name)
        assert t.reward_form == "parts"
        assert {"part_relative_error_m", "part_relative_angle_rad"} <= set(t.thresholds)
    assert load_task("grasp").reward_form == "board"
    assert "grip_slip_m" in load_task("grasp").thresholds


def test_learn_table_and_reward_form_are_read() -> None:
    data = _builtin("assembly")
    data["learn"] = {"method": "reps", "kl_bound": 0.8, "expand": False}
    data["reward"] = {"form": "eq34"}
    t = parse_task(data, "x.toml")
    assert dict(t.learn) == {"method": "reps", "kl_bound": 0.8, "expand": False}
    assert t.reward_form == "eq34"
    del data["learn"], data["reward"]
    t = parse_task(data, "x.toml")
    assert dict(t.learn) == {} and t.reward_form == "parts"


def test_a_key_hold_that_overlaps_the_next_key_is_refused_at_load() -> None:
    data = _builtin("assembly")
    keys = data["demonstrator"]["keys"]
    keys[1]["hold"] = keys[2]["time"] - keys[1]["time"]
    with pytest.raises(TaskFileError, match=r"demonstrator: keys\[2\].time = .* must be after keys\[1\].time \+ hold"):
        parse_task(data)


def test_the_task_keys_are_the_demonstrators_key_poses() -> None:
    from dereps.demos.demonstrator import DemonstratorSpec, KeyPose
    from dereps.tasks import spec

    dem = load_task("grasp").demonstrator
    assert isinstance(dem, DemonstratorSpec) and all(isinstance(k, KeyPose) for k in dem.keys)
    with pytest.warns(DeprecationWarning, match="KeyPose"):
        assert spec.KeySpec is KeyPose
