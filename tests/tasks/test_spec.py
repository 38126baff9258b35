"""Task files: built-ins load; every malformed key gives a TaskFileError naming it."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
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
    ("mating.axis", [0.0, 1.0], "mating.axis"),
    ("mating.axis", [0.0, 0.0, 0.0], "zero norm"),
    ("mating.depth", 1.0, "mating.depth"),
]


@pytest.mark.parametrize(("path", "value"), [("task.name", "\x1b]0;pwned\x07\x1b[2J"),
                                             ("task.description", "a\u202eb")])
def test_strings_with_terminal_control_characters_are_refused(path: str, value: str) -> None:
    """A task name is printed (progress bar, summary line): escape codes would reach the
    terminal.  The message shows them escaped."""
    data = _mutate(_builtin("assembly"), path, value)
    with pytest.raises(TaskFileError) as info:
        parse_task(data, "assembly.toml")
    assert str(info.value) == (f"assembly.toml: {path} = {value!r} holds control characters "
                               "(they would be sent to the terminal)")
    assert all(c.isprintable() for c in str(info.value))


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


def test_a_key_with_a_newline_is_named_escaped_on_one_line() -> None:
    data = _builtin("assembly")
    data["thresholds"]["a\nb"] = 1.0
    with pytest.raises(TaskFileError) as info:
        check_thresholds(parse_task(data))
    assert "\n" not in str(info.value)
    assert "thresholds.a\\nb" in str(info.value)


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
    assert parse_task(data).demonstrator.config.carry_from == 2.0
    data["demonstrator"]["carry_from"] = 3.9
    with pytest.raises(TaskFileError, match=r"demonstrator.carry_from = 3.9 s: must be at or before a key time"):
        parse_task(data)
    data["demonstrator"]["carry_from"] = "soon"
    with pytest.raises(TaskFileError, match="demonstrator.carry_from must be a number"):
        parse_task(data)


def test_reward_supremum_of_each_kind() -> None:
    assert load_task("assembly").reward_supremum == 0.0  # Eq. 34: minus a cost
    assert load_task("grasp").reward_supremum == 1.0  # Eq. 33: exp(-cost)


def test_huge_quaternions_are_scaled_before_they_are_normalised() -> None:
    """[1e300, 1e300, 0, 0] is the unit quaternion [0.707, 0.707, 0, 0] (its norm used to
    overflow, giving the zero quaternion); a tiny one is refused as zero; no warnings."""
    import warnings

    import numpy as np

    for quat, want in (([1e300, 1e300, 0.0, 0.0], [2**-0.5, 2**-0.5, 0.0, 0.0]),
                       ([0.0, 0.0, 0.0, 5e-324], [0.0, 0.0, 0.0, 1.0])):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            data = _mutate(_builtin("assembly"), "demonstrator.keys.0.quat", [quat, quat])
            if want[3] == 1.0:
                with pytest.raises(TaskFileError, match=r"keys\[0\].quat: quaternion of zero norm"):
                    parse_task(data, "assembly.toml")
                continue
            got = parse_task(data, "assembly.toml").demonstrator.keys[0].quat
        np.testing.assert_allclose(got, [want, want], rtol=0, atol=1e-15)


@pytest.mark.parametrize(("path", "value", "match"), [
    ("task.n_steps", 2**64, "task.n_steps = 18446744073709551616 is out of range [10, 10000]"),
    ("task.duration", -(2**70), "task.duration = -1180591620717411303424 is out of range"),
    ("targets.0.pos", [2**1100, 0, 0], "targets[0].pos must be an array of numbers"),
    ("targets.0.pos", [1e300, 0.0, 0.0], "targets[0].pos has an entry beyond +-1000"),
    ("demonstrator.keys.1.pos", [[0.4, 0.2, 1e5], [0.4, -0.2, 0.1]], "keys[1].pos has an entry beyond"),
])
def test_integers_beyond_int64_and_huge_vectors_name_the_key(path: str, value: object,
                                                             match: str) -> None:
    import warnings

    data = _mutate(_builtin("assembly"), path, value)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(TaskFileError, match=match.replace("[", r"\[").replace("]", r"\]")
                           .replace("+", r"\+")):
            parse_task(data, "assembly.toml")


def test_two_grasps_by_one_arm_at_the_same_instant_are_refused() -> None:
    data = _builtin("assembly")
    data["grasps"].append(dict(data["grasps"][0]))
    with pytest.raises(TaskFileError, match=r"grasps\[2\]: arm 0 already grasps '\w+' at t = 2 s "
                       r"\(grasps\[0\]\); an arm grasps one object at a time"):
        parse_task(data, "assembly.toml")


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


def test_limit_thresholds_default_to_the_limits_and_cannot_exceed_them() -> None:
    data = _builtin("assembly")
    for k in ("joint_position_usage", "joint_speed_usage", "joint_accel_usage", "joint_jerk_usage"):
        del data["thresholds"][k]
    t = parse_task(data)
    assert [t.thresholds[k] for k in ("joint_position_usage", "joint_speed_usage",
                                      "joint_accel_usage", "joint_jerk_usage")] == [1.0] * 4
    data["thresholds"]["joint_speed_usage"] = 1.2
    with pytest.raises(TaskFileError, match=r"thresholds.joint_speed_usage"):
        parse_task(data)
    data["thresholds"]["joint_speed_usage"] = 0.8
    data["reward"]["limit_weight"] = -1.0
    with pytest.raises(TaskFileError, match=r"reward.limit_weight"):
        parse_task(data)


def test_the_rig_takes_limits_postures_and_base_poses_per_arm() -> None:
    from dereps.robots.joint_limits import FR3

    data = _builtin("assembly")
    data["rig"]["limits"] = "fr3"
    data["rig"]["arms"] = [
        {"pos": [0.0, 0.4, 0.0], "quat": [0.9238795, 0.0, 0.0, -0.3826834]},  # turned -45 deg
        {"pos": [0.05, -0.35, 0.02], "q_init": [0.1, -0.7, 0.0, -2.3, 0.0, 1.6, -0.8]},
    ]
    rig = parse_task(data).rig.build()
    assert rig.limits is FR3
    pos, quat = rig.arm_base_world()
    np.testing.assert_allclose(pos, [[0.0, 0.4, 0.0], [0.05, -0.35, 0.02]])
    np.testing.assert_allclose(quat[0], [0.9238795, 0.0, 0.0, -0.3826834], atol=1e-7)
    np.testing.assert_allclose(rig.q_init[1], [0.1, -0.7, 0.0, -2.3, 0.0, 1.6, -0.8])
    np.testing.assert_allclose(rig.q_init[0], data["rig"]["q_init"])  # the rig's own
    data["rig"]["limits"] = "ur5"
    with pytest.raises(TaskFileError, match=r"rig.limits.*panda.*fr3"):
        parse_task(data)
    data["rig"]["limits"] = "fr3"
    data["rig"]["arms"][1]["q_init"] = [0.0, 0.0, 0.0, -2.0, 0.0, 0.3, 0.0]  # FR3 joint 6 >= 0.5445
    with pytest.raises(TaskFileError, match=r"rig: arm1.q_init .* outside the fr3 joint limits"):
        parse_task(data)
    data["rig"]["arms"] = data["rig"]["arms"][:1]
    with pytest.raises(TaskFileError, match=r"rig.arms has 1 tables; the rig has 2 arms"):
        parse_task(data)


def test_gn_trim_inf_means_no_trimming_in_a_task_file_too() -> None:
    """[learn] gn_trim = inf is accepted (as --set gn_trim=inf); other keys stay finite."""
    data = _builtin("assembly")
    data["learn"]["gn_trim"] = float("inf")
    assert parse_task(data).learn["gn_trim"] == float("inf")
    data["learn"]["gn_trim"] = float("nan")
    with pytest.raises(TaskFileError, match="learn.gn_trim"):
        parse_task(data)
    del data["learn"]["gn_trim"]
    data["learn"]["prior_scale"] = float("inf")
    with pytest.raises(TaskFileError, match="learn.prior_scale"):
        parse_task(data)
