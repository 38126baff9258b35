"""Multi-arm space tasks: TOML keys of space rigs and the reward option, rewards with
known answers, the LfD-only baseline, a short kinematic learn, a MuJoCo floating rollout."""

from __future__ import annotations

import copy
import tomllib
from importlib import resources

import numpy as np
import pytest

from dereps.errors import TaskFileError
from dereps.rotations import quat_from_axis_angle, rotate
from dereps.sim.rollout import Rollout
from dereps.tasks.reward import check_thresholds, evaluate, metric_names
from dereps.tasks.spec import builtin_tasks, load_task, parse_task

SPACE_TASKS = ("space_assembly3", "space_capture4")


def _data(name: str) -> dict:
    return tomllib.loads(resources.files("dereps.tasks").joinpath(f"{name}.toml").read_text())


def _rollout(task, K: int = 2) -> Rollout:
    """Every arm exactly at its targets at the target times; objects at their docked poses."""
    t = task.time
    G, A = t.size, task.n_arms
    ee = np.zeros((K, G, A, 3))
    for p in task.targets:  # hold each target over the two steps around its time
        i = np.searchsorted(t, p.time)
        ee[:, max(i - 1, 0) : i + 1, p.arm] = p.pos
    names = task.scene.object_names
    objs = {o.name: o for o in task.scene.objects}
    obj_pos = np.zeros((K, G, len(names), 3))
    for o, obj in enumerate(task.scene.objects):
        obj_pos[:, :, o] = obj.pos
    for g in task.scene.grasps:  # docked: object = dock TCP - grasp point (attitude kept)
        dock = next(p for p in task.targets if p.label == "dock" and p.arm == g.arm)
        obj_pos[:, :, names.index(g.obj)] = dock.pos - rotate(objs[g.obj].quat, g.point)
    return Rollout(
        backend="test", time=t, ee_pos=ee, ee_quat=np.tile([0.0, 1, 0, 0], (K, G, A, 1)),
        joint_pos=np.zeros((K, G, A, 7)), joint_vel=np.zeros((K, G, A, 7)), object_names=names,
        object_pos=obj_pos, object_quat=np.tile([1.0, 0, 0, 0], (K, G, len(names), 1)),
        base_pos=np.zeros((K, G, 3)), base_quat=np.tile([1.0, 0, 0, 0], (K, G, 1)),
        failed=np.zeros(K, bool), failure=("",) * K, ik_error=np.zeros(K),
    )


# ------------------------------------------------------------------ task files


@pytest.mark.parametrize(("name", "n_arms"), [("space_assembly3", 3), ("space_capture4", 4)])
def test_builtin_space_tasks_load(name: str, n_arms: int) -> None:
    assert name in builtin_tasks()
    task = load_task(name)
    check_thresholds(task)
    assert task.n_arms == n_arms and task.rig.layout == "space" and task.rig.floating
    assert task.base_penalty == 0.0  # the reaction-aware term is off by default
    rig = task.rig.build()
    assert rig.n_arms == n_arms and rig.floating is not None and rig.in_space
    assert rig.floating.mass == 400.0
    np.testing.assert_allclose(rig.floating.inertia, [96.0, 64.33, 64.33])
    # grip and dock targets for every arm; the demonstrator has every arm's keys
    for label in ("grip", "dock"):
        assert sorted(p.arm for p in task.targets if p.label == label) == list(range(n_arms))
    assert all(k.pos.shape == (n_arms, 3) for k in task.demonstrator.keys)
    # the demonstrator starts at the rig's home TCP poses, or (space_assembly3, whose
    # fingertips would start 2 mm from a handle) at most 5 cm straight out of them along
    # +x, the direction the arms point, with the home orientation
    p0, q0 = rig.initial_tcp()
    k0 = task.demonstrator.keys[0]
    out = k0.pos - p0
    np.testing.assert_allclose(out[:, 1:], 0.0, atol=1e-4)
    assert np.all((out[:, 0] > -1e-4) & (out[:, 0] <= 0.05))
    np.testing.assert_allclose(np.abs(np.sum(k0.quat * q0, axis=-1)), 1.0, atol=1e-6)
    names = metric_names(task)
    assert {f"grip_error_arm{a}_m" for a in range(n_arms)} <= set(names)
    assert {"base_attitude_change_rad", "base_drift_m"} <= set(names)
    assert ("part_relative_error_m" in names) == (name == "space_assembly3")


def test_rig_keys_reach_the_rig() -> None:
    data = _data("space_assembly3")
    data["rig"].update(n_arms=3, mass=350.0, radius=0.45, inertia=[70.0, 50.0, 45.0],
                       half_size=[0.3, 0.5, 0.5], floating=False, reaction_lead=0)
    rig = parse_task(data).rig.build()
    assert rig.floating is None and rig.in_space
    pos, _ = rig.arm_base_world()
    np.testing.assert_allclose(np.linalg.norm(pos[:, 1:], axis=1), 0.45)
    np.testing.assert_allclose(pos[:, 0], 0.3)
    data["rig"]["floating"] = True
    body = parse_task(data).rig.build().floating
    assert body.mass == 350.0
    np.testing.assert_allclose(body.inertia, [70.0, 50.0, 45.0])


def _mutate(path: str, value: object) -> dict:
    data = copy.deepcopy(_data("space_assembly3"))
    *tables, key = path.split(".")
    node = data
    for t in tables:
        node = node.setdefault(t, {})
    if value is _DELETE:
        del node[key]
    else:
        node[key] = value
    return data


_DELETE = object()


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        ("rig.n_arms", 7, r"rig\.n_arms = 7 is out of range"),
        ("rig.n_arms", 1, r"rig\.n_arms"),
        ("rig.n_arms", _DELETE, r"missing key 'rig\.n_arms'"),
        ("rig.mass", -1.0, r"rig\.mass"),
        ("rig.mass", "heavy", r"rig\.mass must be a number"),
        ("rig.inertia", [1.0, 2.0], r"rig\.inertia must have shape"),
        ("rig.inertia", [1.0, -2.0, 2.0], r"rig\.inertia .* > 0"),
        ("rig.inertia", [1.0, 1.0, 5.0], r"rig\.inertia .*triangle"),
        ("rig.half_size", [0.3, 0.2, 0.6], r"rig\.half_size"),
        ("rig.radius", 0.0, r"rig\.radius"),
        ("rig.base_quat", [0.0, 0.0, 0.0, 0.0], r"rig\.base_quat"),
        ("rig.floating", "yes", r"rig\.floating must be true or false"),
        ("rig.separation", 0.7, r"rig\.separation belongs to layout 'dual_panda'"),
        ("rig.spin", 1.0, r"unknown key 'rig\.spin'"),
        ("reward.base_attitude_weight", -1.0, r"reward\.base_attitude_weight = -1.0 is out of range"),
        ("reward.base_attitude_weight", "high", r"reward\.base_attitude_weight must be a number"),
        ("reward.drift_weight", 1.0, r"unknown key 'reward\.drift_weight'"),
    ],
)
def test_bad_space_keys_name_the_key(path: str, value: object, match: str) -> None:
    with pytest.raises(TaskFileError, match=match):
        parse_task(_mutate(path, value), "space_assembly3.toml")


def test_dual_panda_refuses_space_keys_and_both_penalty_keys_conflict() -> None:
    data = _data("assembly")
    data["rig"]["mass"] = 300.0
    with pytest.raises(TaskFileError, match=r"rig\.mass belongs to layout 'space'"):
        parse_task(data)
    data = _mutate("reward.base_attitude_weight", 10.0)
    data["task"]["base_penalty"] = 5.0
    with pytest.raises(TaskFileError, match="only reward.base_attitude_weight"):
        parse_task(data)
    # the older [task] base_penalty key still works alone
    data = _data("space_assembly3")
    del data["reward"]
    data["task"]["base_penalty"] = 5.0
    assert parse_task(data).base_penalty == 5.0
    # a demonstrator key with the wrong arm count names the key
    data = _data("space_assembly3")
    data["demonstrator"]["keys"][1]["pos"] = data["demonstrator"]["keys"][1]["pos"][:2]
    with pytest.raises(TaskFileError, match=r"demonstrator\.keys\[1\]\.pos must have shape \(3, 3\)"):
        parse_task(data)


# ------------------------------------------------------------------ rewards with known answers


@pytest.mark.parametrize("name", SPACE_TASKS)
def test_reward_sums_every_arms_targets(name: str) -> None:
    task = load_task(name)
    ro = _rollout(task)
    ev = evaluate(task, ro)
    np.testing.assert_allclose(ev.rewards, 0.0, atol=1e-12)
    assert ev.success.all()
    # arm A-1 off by 3 mm at every step of sample 1: Eq. 34 = -w (2 (3e-3)^2) (grip + dock)
    A = task.n_arms
    ee = ro.ee_pos.copy()
    ee[1, :, A - 1, 1] += 3e-3
    ev = evaluate(task, Rollout(**{**ro.__dict__, "ee_pos": ee}))
    assert ev.rewards[0] == pytest.approx(0.0, abs=1e-12)
    # Eq. 34 has both terms; form "parts" of a mating assembly scores the parts at t2 instead
    # of the grippers (the capture keeps Eq. 34's dock terms)
    n_terms = 1 if task.reward_form == "parts" and name == "space_assembly3" else 2
    assert ev.rewards[1] == pytest.approx(-task.reward_rate * n_terms * 9e-6, rel=1e-9)
    assert ev.metrics[f"dock_error_arm{A - 1}_m"][1] == pytest.approx(3e-3)
    assert ev.metrics["grip_error_m"][1] == pytest.approx(3e-3)
    assert not ev.success[1]


def test_part_relative_error_with_a_panel_held_by_two_arms() -> None:
    task = load_task("space_assembly3")
    ro = _rollout(task, K=3)
    assert evaluate(task, ro).metrics["part_relative_error_m"].max() < 1e-12
    obj = ro.object_pos.copy()
    obj[1, :, task.scene.object_names.index("part"), 2] -= 1.5e-3  # part 1.5 mm short in z
    obj[2, :, task.scene.object_names.index("part"), 1] += 1.2e-3  # part 1.2 mm sideways in y: into the wall
    ev = evaluate(task, Rollout(**{**ro.__dict__, "object_pos": obj}))
    # z is the socket's insertion axis ([mating] axis): depth, not lateral offset
    assert ev.metrics["part_relative_error_m"][0] == pytest.approx(0.0, abs=1e-12)
    assert ev.metrics["part_insertion_error_m"][1] == pytest.approx(1.5e-3)
    assert ev.metrics["part_relative_error_m"][1] == pytest.approx(0.0, abs=1e-12)
    assert ev.metrics["part_relative_error_m"][2] == pytest.approx(1.2e-3)
    assert ev.success.tolist() == [True, False, False]


def test_base_attitude_penalty_on_a_known_base_motion() -> None:
    data = _mutate("reward.base_attitude_weight", 2.0e4)
    task = parse_task(data)
    assert task.base_penalty == 2.0e4
    ro = _rollout(task)
    t = task.time
    # sample 0: the body turns 0 -> 10 mrad -> 8 mrad about a tilted axis and drifts 3 mm
    angle = 0.010 * np.sin(np.pi * t / t[-1] * 0.7) / np.sin(np.pi * 0.5)
    axis = np.array([0.3, -0.4, np.sqrt(1 - 0.25)])
    base_quat = ro.base_quat.copy()
    base_quat[0] = quat_from_axis_angle(axis, angle)
    base_pos = ro.base_pos.copy()
    base_pos[0] = np.outer(t / t[-1], [0.0, 3e-3, 0.0])
    ev = evaluate(task, Rollout(**{**ro.__dict__, "base_quat": base_quat, "base_pos": base_pos}))
    theta = angle.max()
    assert theta == pytest.approx(0.010, rel=2e-3)  # the grid samples the peak closely
    assert ev.metrics["base_attitude_change_rad"][0] == pytest.approx(theta, rel=1e-9)
    assert ev.metrics["base_drift_m"][0] == pytest.approx(3e-3, rel=1e-9)
    assert ev.rewards[0] == pytest.approx(-2.0e4 * theta**2, rel=1e-9)  # all targets hit
    assert ev.rewards[1] == pytest.approx(0.0, abs=1e-12)  # sample 1: the base did not move
    # thresholds are on the task errors only: a turning base still succeeds
    assert ev.success.all()
    # weight 0 (the default): the same motion costs nothing
    ev0 = evaluate(load_task("space_assembly3"),
                   Rollout(**{**ro.__dict__, "base_quat": base_quat, "base_pos": base_pos}))
    np.testing.assert_allclose(ev0.rewards, 0.0, atol=1e-12)


# ------------------------------------------------------------------ the pipeline


@pytest.mark.parametrize("name", SPACE_TASKS)
def test_demo_mean_and_lfd_conditioning_miss_the_threshold(name: str) -> None:
    """RL is needed: the kinematic execution lag defeats conditioning on the targets."""
    from dereps.learn import LearnConfig, build_skill
    from dereps.skill import condition_on_task

    skill, promp, _, _ = build_skill(LearnConfig(task=name, backend="kinematic", seed=0))
    ev, ro = skill.evaluate(promp.mean[None])
    assert not ev.success[0] and not ro.failed[0]
    assert ev.metrics["grip_error_m"][0] > 5e-3
    cond = condition_on_task(promp, skill.task)
    ev, _ = skill.evaluate(cond.mean[None])
    assert not ev.success[0]
    assert ev.metrics["grip_error_m"][0] > 3e-3  # measured 6-7 mm (threshold 2 mm)
    # the kinematic backend keeps the base fixed: no reaction to measure
    assert ev.metrics["base_attitude_change_rad"][0] == 0.0


def test_short_kinematic_learn_improves_the_reward() -> None:
    from dereps.learn import config_for_method, learn

    cfg = config_for_method("dereps", task="space_assembly3", backend="kinematic", seed=1,
                            max_updates=4, rollouts=30)
    res = learn(cfg, None, figures=False)
    rewards = [r[res.history_header.index("mean_reward")] for r in res.history]
    assert res.updates == 4
    assert rewards[-1] > rewards[0]
    assert all(b >= a for a, b in zip(rewards, rewards[1:], strict=False))  # revisiting


@pytest.mark.mujoco
def test_mujoco_floating_rollout_reacts_and_the_penalty_prices_it() -> None:
    pytest.importorskip("mujoco")
    from dereps.learn import LearnConfig, build_skill

    skill, promp, _, _ = build_skill(LearnConfig(task="space_assembly3", backend="mujoco",
                                                 seed=0, threads=1))
    ro = skill.rollout(promp.mean[None])
    assert not ro.failed[0], ro.failure
    ev = evaluate(skill.task, ro)
    turn = ev.metrics["base_attitude_change_rad"][0]
    assert 1e-3 < turn < 0.1  # measured 13.6 mrad for the 400 kg body
    assert 1e-4 < ev.metrics["base_drift_m"][0] < 0.02  # measured 2.9 mm
    weighted = parse_task(_mutate("reward.base_attitude_weight", 2.0e4))
    ev_w = evaluate(weighted, ro)
    assert ev_w.rewards[0] == pytest.approx(ev.rewards[0] - 2.0e4 * turn**2, rel=1e-12)
