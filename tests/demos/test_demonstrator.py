"""The synthetic demonstrator: reproducible, smooth, human-like variability around biased keys."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dereps.demos import Demonstration, DemonstratorConfig, DemonstratorSpec, KeyPose, demonstrate
from dereps.demos.demonstrator import _evaluate, _sample_plans, min_jerk
from dereps.errors import ConfigError, InvalidInputError
from dereps.rotations import (
    quat_align,
    quat_angle,
    quat_conjugate,
    quat_from_axis_angle,
    quat_multiply,
    quat_normalize,
    rotate,
)

from .builders import make_keys


def key_poses_at_instants(keys, seed, config):
    """Demos plus each demo's sampled pose nearest to each realised key instant."""
    demos = demonstrate(keys, np.random.default_rng(seed), config)
    bias_pos, bias_rot, plans = _sample_plans(keys, np.random.default_rng(seed), config)
    at_keys = []
    for demo, plan in zip(demos, plans, strict=True):
        idx = np.abs(demo.time[None, :] - plan.arrive[:, None]).argmin(axis=1)
        at_keys.append(demo.poses[idx])
    return demos, plans, bias_pos, bias_rot, np.array(at_keys)  # (D, n, A, 7)


# --------------------------------------------------------------------------- reproducibility


def test_same_seed_same_demos_different_seed_different(keys):
    a = demonstrate(keys, np.random.default_rng(7))
    b = demonstrate(keys, np.random.default_rng(7))
    c = demonstrate(keys, np.random.default_rng(8))
    assert len(a) == 30
    for x, y in zip(a, b, strict=True):
        assert x.time.tobytes() == y.time.tobytes() and x.poses.tobytes() == y.poses.tobytes()
    assert any(x.n_steps != y.n_steps or not np.allclose(x.poses, y.poses) for x, y in zip(a, c, strict=True))
    assert not np.allclose(a[0].poses[0], c[0].poses[0])  # even the start pose (bias) differs


def test_first_demos_do_not_depend_on_n_demos(keys):
    few = demonstrate(keys, np.random.default_rng(3), DemonstratorConfig(n_demos=3))
    many = demonstrate(keys, np.random.default_rng(3), DemonstratorConfig(n_demos=9))
    for x, y in zip(few, many[:3], strict=True):
        assert x.poses.tobytes() == y.poses.tobytes()


def test_output_records(keys):
    demos = demonstrate(keys, np.random.default_rng(0), DemonstratorConfig(n_demos=5, dt=0.01))
    for d in demos:
        assert isinstance(d, Demonstration) and d.n_arms == 2
        assert d.time[0] == keys[0].time
        np.testing.assert_allclose(np.diff(d.time), 0.01, rtol=0, atol=1e-12)
    assert len({d.n_steps for d in demos}) > 1  # lengths vary with the timing


def test_single_arm_keys_from_flat_arrays():
    keys = [KeyPose(0.0, [0, 0, 0], [1, 0, 0, 0]), KeyPose(1.0, [0.1, 0, 0], [0, 0, 0, 2.0])]
    assert keys[1].pos.shape == (1, 3)
    np.testing.assert_array_equal(keys[1].quat, [[0, 0, 0, 1.0]])
    demos = demonstrate(keys, np.random.default_rng(0), DemonstratorConfig(n_demos=2))
    assert demos[0].n_arms == 1


# --------------------------------------------------------------------------- the model


def test_noise_free_demos_pass_exactly_through_the_keys():
    keys = make_keys(3)
    cfg = DemonstratorConfig(n_demos=3, timing_jitter=0.0, key_pos_noise=0.0, key_rot_noise=0.0,
                             bias_pos=0.0, bias_rot=0.0, path_noise=0.0, dt=0.05)
    demos = demonstrate(keys, np.random.default_rng(0), cfg)
    for d in demos:
        assert d.duration == pytest.approx(3.1, abs=1e-9)
        for k in keys:
            i = int(np.argmin(np.abs(d.time - k.time)))
            assert d.time[i] == pytest.approx(k.time, abs=1e-9)
            np.testing.assert_allclose(d.poses[i, :, :3], k.pos, atol=1e-12)
            np.testing.assert_allclose(quat_angle(d.poses[i, :, 3:], k.quat), 0.0, atol=1e-7)
    # minimum-jerk: half way through a move the arm is half way there
    t_mid = 0.2 + 0.8 / 2
    p = _evaluate(_sample_plans(keys, np.random.default_rng(0), cfg)[2][0], np.array([t_mid]))
    np.testing.assert_allclose(p[0, :, :3], (keys[0].pos + keys[1].pos) / 2, atol=1e-12)


def test_min_jerk_profile():
    tau = np.linspace(0, 1, 101)
    s = min_jerk(tau)
    assert s[0] == 0 and s[-1] == 1 and s[50] == pytest.approx(0.5)
    assert np.all(np.diff(s) >= 0)


def test_demos_pass_through_their_noisy_keys_within_the_configured_noise(keys):
    cfg = DemonstratorConfig(n_demos=60)
    _, plans, bias_pos, bias_rot, at_keys = key_poses_at_instants(keys, 1, cfg)
    realised_pos = np.array([p.pos for p in plans])  # (D, n, A, 3)
    realised_quat = np.array([p.quat for p in plans])
    # the sampled demo reaches its realised key pose (velocity is zero there)
    np.testing.assert_allclose(at_keys[..., :3], realised_pos, atol=5e-5)
    assert np.max(quat_angle(at_keys[..., 3:], realised_quat)) < 1e-4
    # realised keys scatter around the biased keys with std key_pos_noise per axis
    nominal = np.stack([k.pos for k in keys])
    offsets = realised_pos - nominal - bias_pos
    assert np.std(offsets) == pytest.approx(cfg.key_pos_noise, rel=0.1)
    assert np.max(np.abs(offsets)) < 5 * cfg.key_pos_noise
    nominal_q = np.stack([k.quat for k in keys])
    angles = quat_angle(realised_quat, nominal_q)
    assert np.max(angles) < cfg.bias_rot + 5 * np.sqrt(3) * cfg.key_rot_noise
    # the bias has exactly the configured size
    np.testing.assert_allclose(np.linalg.norm(bias_pos, axis=-1), cfg.bias_pos, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(bias_rot, axis=-1), cfg.bias_rot, rtol=1e-12)


def test_mean_over_demos_misses_the_keys_by_about_the_bias(keys):
    cfg = DemonstratorConfig(n_demos=60)
    _, _, bias_pos, bias_rot, at_keys = key_poses_at_instants(keys, 2, cfg)
    nominal = np.stack([k.pos for k in keys])
    miss = np.linalg.norm(at_keys[..., :3].mean(axis=0) - nominal, axis=-1)  # (n, A)
    standard_error = cfg.key_pos_noise / np.sqrt(cfg.n_demos)  # per axis, 0.8 mm
    assert np.all(np.abs(miss - cfg.bias_pos) < 4 * standard_error)
    assert np.all(miss > 0.5 * cfg.bias_pos)  # so learning is needed
    q = at_keys[..., 3:]
    q = quat_align(q, q[:1])
    mean_q = quat_normalize(q.mean(axis=0))
    miss_rot = quat_angle(mean_q, np.stack([k.quat for k in keys]))
    rot_error = cfg.key_rot_noise / np.sqrt(cfg.n_demos)
    assert np.all(np.abs(miss_rot - cfg.bias_rot) < 4 * np.sqrt(3) * rot_error)


def test_timing_varies_by_the_configured_jitter(keys):
    j = 0.08
    cfg = DemonstratorConfig(n_demos=200, timing_jitter=j, dt=0.01)
    demos = demonstrate(keys, np.random.default_rng(4), cfg)
    nominal = keys[-1].time + keys[-1].hold - keys[0].time
    ratio = np.array([d.duration for d in demos]) / nominal
    # duration = g * sum of jittered parts, both factors in [1 - j, 1 + j]
    assert np.all(ratio >= (1 - j) ** 2 - cfg.dt / nominal)
    assert np.all(ratio <= (1 + j) ** 2)
    assert np.mean(ratio) == pytest.approx(1.0, abs=0.02)
    parts = np.array([0.2, 0.8, 0.3, 0.9, 0.0, 0.8, 0.1]) / nominal  # holds and moves
    expected_std = j / np.sqrt(3) * np.sqrt(1 + np.sum(parts**2))
    assert np.std(ratio) == pytest.approx(expected_std, rel=0.2)
    # the segments are jittered individually, not just scaled together
    plans = _sample_plans(keys, np.random.default_rng(4), cfg)[2]
    grasp_share = np.array([(p.arrive[2] - p.arrive[1]) / (p.end - p.arrive[0]) for p in plans])
    assert np.std(grasp_share) > 0.01
    no_jitter = demonstrate(keys, np.random.default_rng(4), dataclasses.replace(cfg, timing_jitter=0.0))
    assert {d.n_steps for d in no_jitter} == {int(round(nominal / cfg.dt)) + 1}


def test_arms_share_the_timing():
    keys = make_keys(2)
    cfg = DemonstratorConfig(n_demos=4, path_noise=0.0)
    plan = _sample_plans(keys, np.random.default_rng(5), cfg)[2][0]
    t = np.linspace(plan.arrive[0], plan.end, 2001)
    speed = np.linalg.norm(np.diff(_evaluate(plan, t)[..., :3], axis=0), axis=-1)  # (N-1, A)
    still = speed < 1e-12
    np.testing.assert_array_equal(still[:, 0], still[:, 1])  # both dwell at the same instants
    assert 0.05 < still[:, 0].mean() < 0.3


def test_path_noise_is_smooth_small_and_zero_at_the_keys(keys):
    cfg = DemonstratorConfig(n_demos=20)
    noisy = demonstrate(keys, np.random.default_rng(6), cfg)
    clean = demonstrate(keys, np.random.default_rng(6), dataclasses.replace(cfg, path_noise=0.0))
    plans = _sample_plans(keys, np.random.default_rng(6), cfg)[2]
    diffs = []
    for a, b, plan in zip(noisy, clean, plans, strict=True):
        assert a.time.tobytes() == b.time.tobytes()  # same draws: only the noise differs
        diff = a.poses[..., :3] - b.poses[..., :3]
        diffs.append(diff)
        np.testing.assert_array_equal(a.poses[..., 3:], b.poses[..., 3:])
        for k in plan.arrive:  # zero (to third order) at the key instants
            i = int(np.argmin(np.abs(a.time - k)))
            assert np.max(np.abs(diff[i])) < 1e-6
    diffs = np.concatenate(diffs)
    moving = np.abs(diffs) > 0
    # std path_noise at mid-move, shaped by the window (4 tau (1 - tau))^3 whose
    # rms over a move is sqrt(4^6 B(7, 7)) = 0.584
    assert np.std(diffs[moving]) == pytest.approx(cfg.path_noise * 0.584, rel=0.2)
    assert np.max(np.abs(diffs)) < 6 * cfg.path_noise


def max_jerk_bound(plan) -> float:
    """sup |p'''| of the noise-free minimum-jerk motion: 60 |dp| / D^3 per axis."""
    moves = np.diff(plan.pos, axis=0)  # (n-1, A, 3)
    durations = plan.arrive[1:] - plan.depart[:-1]
    return float(np.max(60.0 * np.abs(moves) / durations[:, None, None] ** 3))


def max_speed_bound(plan) -> float:
    """Peak speed of the noise-free minimum-jerk motion: 1.875 |dp| / D."""
    moves = np.linalg.norm(np.diff(plan.pos, axis=0), axis=-1)  # (n-1, A)
    durations = plan.arrive[1:] - plan.depart[:-1]
    return float(np.max(1.875 * moves / durations[:, None]))


def test_motion_is_smooth(keys):
    cfg = DemonstratorConfig(n_demos=10, dt=0.01)
    clean_cfg = dataclasses.replace(cfg, path_noise=0.0)
    for config, slack in ((clean_cfg, 1.0 + 1e-6), (cfg, 1.5)):
        demos = demonstrate(keys, np.random.default_rng(9), config)
        plans = _sample_plans(keys, np.random.default_rng(9), config)[2]
        for d, plan in zip(demos, plans, strict=True):
            p = d.poses[..., :3]
            jerk = np.diff(p, n=3, axis=0) / cfg.dt**3
            assert np.max(np.abs(jerk)) <= slack * max_jerk_bound(plan)
            step = np.linalg.norm(np.diff(p, axis=0), axis=-1)  # no jumps
            assert np.max(step) <= slack * max_speed_bound(plan) * cfg.dt
            assert max_speed_bound(plan) < 0.6  # m/s, for these keys
            # orientations: no jumps either (consecutive samples < 0.02 rad apart)
            assert np.max(quat_angle(d.poses[1:, :, 3:], d.poses[:-1, :, 3:])) < 0.02


def test_quaternions_unit_and_sign_continuous(keys):
    demos = demonstrate(keys, np.random.default_rng(10), DemonstratorConfig(n_demos=10))
    first = demos[0].poses[0, :, 3:]
    for d in demos:
        q = d.poses[..., 3:]
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
        assert np.min(np.sum(q[1:] * q[:-1], axis=-1)) > 0.99  # no sign flips in time
        assert np.min(np.sum(q[0] * first, axis=-1)) > 0.9  # same sign across demos


def test_orientation_interpolation_takes_the_given_sign_chain():
    """Keys given with flipped signs still give a continuous, short rotation."""
    q1 = np.array([[np.cos(0.4), 0.0, 0.0, np.sin(0.4)]])
    keys = [KeyPose(0.0, [0, 0, 0], [1, 0, 0, 0]), KeyPose(1.0, [0, 0, 0], -q1)]
    cfg = DemonstratorConfig(n_demos=2, key_rot_noise=0.0, bias_rot=0.0)
    d = demonstrate(keys, np.random.default_rng(0), cfg)[0]
    q = d.poses[:, 0, 3:]
    assert np.min(np.sum(q[1:] * q[:-1], axis=-1)) > 0.99
    assert quat_angle(q[-1], q1[0]) < 1e-3 and np.max(quat_angle(q, [1, 0, 0, 0])) < 0.8 + 1e-3


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("field", "value", "valid"),
    [
        ("n_demos", 1, ">= 2"),
        ("n_demos", 2.0, ">= 2"),
        ("n_demos", True, ">= 2"),
        ("dt", 0.0, r"\(0, 1\] s"),
        ("dt", -0.01, r"\(0, 1\] s"),
        ("dt", float("nan"), r"\(0, 1\] s"),
        ("timing_jitter", 0.6, r"\[0, 0.5\]"),
        ("timing_jitter", -0.01, r"\[0, 0.5\]"),
        ("key_pos_noise", -1e-3, r"\[0, 1\] m"),
        ("key_rot_noise", float("inf"), r"\[0, 1\] rad"),
        ("bias_pos", 2.0, r"\[0, 1\] m"),
        ("bias_rot", "0.1", r"\[0, 1\] rad"),
        ("path_noise", None, r"\[0, 1\] m"),
    ],
)
def test_config_validation_names_field_and_range(field, value, valid):
    with pytest.raises(ConfigError, match=rf"^{field} must be .*{valid}"):
        DemonstratorConfig(**{field: value})


def test_config_is_frozen_and_accepts_numpy_scalars():
    cfg = DemonstratorConfig(n_demos=np.int64(5), dt=np.float32(0.01))
    assert cfg.n_demos == 5 and isinstance(cfg.n_demos, int) and isinstance(cfg.dt, float)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.dt = 0.1  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"pos": np.zeros((2, 2))}, r"pos must have shape \(A, 3\)"),
        ({"quat": np.ones((1, 4))}, r"quat must have shape \(A, 4\) = \(2, 4\)"),
        ({"quat": np.zeros((2, 4))}, "zero norm"),
        ({"pos": [[0, 0, np.nan], [0, 0, 0]]}, "NaN or inf"),
        ({"pos": [["a", 0, 0], [0, 0, 0]]}, "not numeric"),
        ({"hold": -0.1}, "hold must be >= 0"),
        ({"time": float("inf")}, "time must be finite"),
        ({"time": None}, "time must be a number"),
    ],
)
def test_key_pose_validation(kwargs, match):
    args = {"time": 0.0, "pos": np.zeros((2, 3)), "quat": np.tile([1.0, 0, 0, 0], (2, 1))}
    args.update(kwargs)
    with pytest.raises(InvalidInputError, match=match):
        KeyPose(**args)


def test_keys_validation(keys):
    rng = np.random.default_rng(0)
    with pytest.raises(InvalidInputError, match="at least 2 key poses, got 1"):
        demonstrate(keys[:1], rng)
    with pytest.raises(InvalidInputError, match=r"keys\[2\].time = 1.0 s must be after keys\[1\].time \+ hold = 1.3 s"):
        demonstrate([keys[0], keys[1], dataclasses.replace(keys[2], time=1.0)], rng)
    with pytest.raises(InvalidInputError, match="different arm counts"):
        demonstrate([keys[0], KeyPose(5.0, [0, 0, 0], [1, 0, 0, 0])], rng)
    with pytest.raises(InvalidInputError, match="not a KeyPose"):
        demonstrate([keys[0], (1.0, None, None)], rng)
    with pytest.raises(InvalidInputError, match="numpy.random.Generator"):
        demonstrate(keys, 42)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="DemonstratorConfig"):
        demonstrate(keys, rng, {"n_demos": 3})  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="dt = 1.0 s is too coarse"):
        short = [KeyPose(0.0, keys[0].pos, keys[0].quat), KeyPose(0.5, keys[1].pos, keys[1].quat)]
        demonstrate(short, rng, DemonstratorConfig(dt=1.0))


# --------------------------------------------------------------------------- carried object


def carry_keys() -> list[KeyPose]:
    """Two arms: approach, grasp a bar at t = 1 s, then carry it (lift, then turn it by 0.05 rad)."""
    down = np.array([0.0, 1.0, 0.0, 0.0])
    q_turn = quat_from_axis_angle([1.0, 0.0, 0.0], 0.05)
    grasp = np.array([[0.5, 0.17, 0.12], [0.5, -0.17, 0.12]])
    lift = grasp + [0.0, 0.0, 0.10]
    turned = lift[0] + rotate(q_turn, lift - lift[0]) + [0.05, 0.0, 0.05]
    return [
        KeyPose(0.0, [[0.3, 0.35, 0.45], [0.3, -0.35, 0.45]], [down, down]),
        KeyPose(1.0, grasp, [down, down], hold=0.3),
        KeyPose(2.2, lift, [down, down]),
        KeyPose(3.4, turned, quat_multiply(q_turn, np.stack([down, down])), hold=0.2),
    ]


def relative_pose(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arm 1's position (T, 3) and orientation (T, 4) in arm 0's TCP frame."""
    q0 = poses[:, 0, 3:]
    p_rel = rotate(quat_conjugate(q0), poses[:, 1, :3] - poses[:, 0, :3])
    return p_rel, quat_multiply(quat_conjugate(q0), poses[:, 1, 3:])


def test_a_carried_object_keeps_the_arms_relative_pose() -> None:
    """With no grip compliance the arms move rigidly together from the grasp on."""
    cfg = DemonstratorConfig(n_demos=6, carry_from=1.0, carry_pos_noise=0.0, carry_rot_noise=0.0)
    keys = carry_keys()
    demos = demonstrate(keys, np.random.default_rng(4), cfg)
    _, _, plans = _sample_plans(keys, np.random.default_rng(4), cfg)
    spreads = []
    for demo, plan in zip(demos, plans, strict=True):
        carried = demo.time >= plan.arrive[1]
        p_rel, q_rel = relative_pose(demo.poses[carried])
        # rigid within the chord error r theta^2 / 8 = 0.11 mm of interpolating the turn linearly
        np.testing.assert_allclose(p_rel, np.broadcast_to(p_rel[0], p_rel.shape), atol=2e-4)
        np.testing.assert_allclose(quat_angle(q_rel, q_rel[0]), 0.0, atol=1e-9)
        at_keys = np.abs(demo.time[None] - plan.arrive[1:, None]).argmin(axis=1)
        p_key, _ = relative_pose(demo.poses[at_keys])
        np.testing.assert_allclose(p_key, np.broadcast_to(p_key[0], p_key.shape), atol=1e-5)
        spreads.append(p_rel[0])
    # the grasp itself stays independent per arm: the relative pose differs between demos
    assert np.std(np.array(spreads), axis=0).max() > 1e-3


def test_grip_compliance_is_the_only_relative_motion_of_a_carry() -> None:
    cfg = DemonstratorConfig(n_demos=200, carry_from=1.0, carry_pos_noise=1e-3, carry_rot_noise=2e-3)
    keys = carry_keys()
    _, _, plans = _sample_plans(keys, np.random.default_rng(5), cfg)
    rel = []
    for plan in plans:
        p_rel, _ = relative_pose(np.concatenate([plan.pos, plan.quat], axis=-1))
        rel.append(p_rel[2:] - p_rel[1])  # change since the grasp key
    rel = np.array(rel)  # (D, 2, 3)
    # two independent compliance draws of std 1 mm (plus arm 0's rotation noise on a 0.34 m lever)
    std = rel.reshape(-1, 3).std(axis=0)
    assert np.all(std > 1.2e-3) and np.all(std < 2.0e-3)


def test_without_a_carry_the_demos_are_unchanged(keys) -> None:
    a = demonstrate(keys, np.random.default_rng(7), DemonstratorConfig(n_demos=4))
    b = demonstrate(keys, np.random.default_rng(7), DemonstratorConfig(n_demos=4, carry_pos_noise=0.3))
    for x, y in zip(a, b, strict=True):
        assert x.poses.tobytes() == y.poses.tobytes()


def test_carry_validation() -> None:
    keys = carry_keys()
    with pytest.raises(InvalidInputError, match="carry_from = 3.5 s must be at or before"):
        demonstrate(keys, np.random.default_rng(0), DemonstratorConfig(carry_from=3.5))
    bad = list(keys)
    bad[2] = KeyPose(2.2, bad[2].pos + [[0.0, 0.0, 0.0], [0.0, 0.0, 0.01]], bad[2].quat)
    with pytest.raises(InvalidInputError, match=r"key 2 of arm 1 is not a rigid carry .*10.00 mm"):
        demonstrate(bad, np.random.default_rng(0), DemonstratorConfig(carry_from=1.0))
    with pytest.raises(ConfigError, match="carry_from must be a finite time"):
        DemonstratorConfig(carry_from=float("nan"))
    with pytest.raises(ConfigError, match=r"carry_rot_noise must be in \[0, 1\] rad"):
        DemonstratorConfig(carry_rot_noise=-1.0)


# --------------------------------------------------------------------------- the spec of a task


def test_a_demonstrator_spec_demonstrates_exactly_as_its_keys_and_config(keys):
    cfg = DemonstratorConfig(n_demos=4, path_noise=0.003)
    spec = DemonstratorSpec(tuple(keys), cfg)
    for n in (None, 2):
        got = spec.demonstrate(np.random.default_rng(5), n)
        want = demonstrate(keys, np.random.default_rng(5), dataclasses.replace(cfg, n_demos=n or 4))
        assert len(got) == (n or 4)
        for x, y in zip(got, want, strict=True):
            assert x.poses.tobytes() == y.poses.tobytes() and x.time.tobytes() == y.time.tobytes()


def test_a_demonstrator_spec_checks_its_keys_and_config(keys):
    with pytest.raises(InvalidInputError, match="at least 2 key poses"):
        DemonstratorSpec(tuple(keys[:1]))
    late = dataclasses.replace(keys[0], hold=keys[1].time - keys[0].time)
    with pytest.raises(InvalidInputError, match=r"keys\[1\].time"):
        DemonstratorSpec((late, *keys[1:]))
    with pytest.raises(ConfigError, match="DemonstratorConfig"):
        DemonstratorSpec(tuple(keys), {"n_demos": 3})  # type: ignore[arg-type]


def test_the_flat_parameters_of_a_demonstrator_spec_are_deprecated(keys):
    spec = DemonstratorSpec(tuple(keys), DemonstratorConfig(dt=0.01))
    with pytest.warns(DeprecationWarning, match=r"DemonstratorSpec.config.dt"):
        assert spec.dt == 0.01
    with pytest.raises(AttributeError):
        _ = spec.no_such_parameter
