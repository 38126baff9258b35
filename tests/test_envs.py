"""Tests of the Gymnasium environments (dereps.envs)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from dereps.envs import ENV_IDS, DualArmAssembly, DualArmGrasp, EpisodicProMPEnv
from dereps.errors import ConfigError, InvalidInputError
from dereps.learn import LearnConfig, build_skill
from dereps.sim.rollout import PoseCommand
from dereps.sim.stepper import pose_increments
from dereps.tasks.reward import evaluate
from tests.sim.test_stepper import smooth_increments


def _run(env: gym.Env, actions: np.ndarray, seed: int | None = 0, options=None):
    obs, _ = env.reset(seed=seed, options=options)
    out, total = [obs], 0.0
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        total += r
        if term or trunc:
            break
    return np.array(out), total, term, trunc, info


# --------------------------------------------------------------------------- registration, checker


def test_ids_are_registered_on_import() -> None:
    for env_id, entry in ENV_IDS.items():
        assert gym.spec(env_id).entry_point == entry
    env = gym.make("dereps/DualArmGrasp-v0")
    assert isinstance(env.unwrapped, DualArmGrasp)
    env.close()
    # "module:id" imports the module first (gymnasium 1.x has no plugin entry points)
    env = gym.make("dereps.envs:dereps/DualArmAssembly-v0")
    assert isinstance(env.unwrapped, DualArmAssembly)
    env.close()


@pytest.mark.parametrize("make", [DualArmAssembly, DualArmGrasp,
                                  lambda: EpisodicProMPEnv("assembly", n_demos=8)])
def test_check_env_passes(make) -> None:
    env = make()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the checker's advice on unnormalised boxes
        check_env(env, skip_render_check=True)


# --------------------------------------------------------------------------- step-based envs


@pytest.mark.parametrize("cls, obs_dim", [(DualArmAssembly, 61), (DualArmGrasp, 52)])
def test_reset_and_step_shapes_and_dtypes(cls, obs_dim: int) -> None:
    env = cls()
    assert env.observation_space.shape == (obs_dim,) and env.action_space.shape == (12,)
    assert env.action_space.dtype == np.float32
    obs, info = env.reset(seed=3)
    assert obs.shape == (obs_dim,) and obs.dtype == np.float32 and obs in env.observation_space
    assert info == {"step": 0, "phase": 0.0}
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert obs.shape == (obs_dim,) and obs.dtype == np.float32 and obs in env.observation_space
    assert isinstance(r, float) and r == 0.0
    assert term is False and trunc is False
    assert info["step"] == 1 and 0 < info["phase"] < 1
    assert isinstance(info["ik_ok"], bool) and isinstance(info["clipped"], bool)
    # phase is observed: the layout puts it after the joint positions and velocities
    s = env.stepper.layout.slices()
    assert obs[s["phase"]][0] == pytest.approx(info["phase"], rel=1e-6)


def test_truncated_exactly_at_the_last_step() -> None:
    env = DualArmAssembly()
    env.reset(seed=0)
    H = env.stepper.horizon
    assert H == env.task.n_steps - 1
    zero = np.zeros(12, np.float32)
    for k in range(1, H):
        _, r, term, trunc, _ = env.step(zero)
        assert (r, term, trunc) == (0.0, False, False), k
    _, r, term, trunc, info = env.step(zero)
    assert trunc is True and term is False
    assert info["step"] == H and info["phase"] == 1.0
    assert r == info["reward"] and set(info["metrics"]) and info["failed"] is False
    with pytest.raises(InvalidInputError, match="over"):
        env.step(zero)
    env.reset()  # a new episode after the end
    assert env.step(zero)[3] is False


@pytest.mark.parametrize("seed", [0, 1])
def test_same_seed_same_numbers(seed: int) -> None:
    a, b = DualArmAssembly(), DualArmAssembly()
    a.action_space.seed(seed)
    acts = [a.action_space.sample() * 0.1 for _ in range(a.stepper.horizon)]
    ra = _run(a, acts, seed=seed)
    rb = _run(b, acts, seed=seed)
    np.testing.assert_array_equal(ra[0], rb[0])
    assert ra[1] == rb[1]
    # seeding the env seeds its np_random (the dynamics are deterministic)
    a.reset(seed=seed)
    x = a.np_random.random()
    b.reset(seed=seed)
    assert b.np_random.random() == x


@pytest.mark.parametrize("task, seed", [("assembly", 0), ("assembly", 1), ("grasp", 2)])
def test_return_equals_the_task_reward_and_the_episodic_backend(task: str, seed: int) -> None:
    """The return is evaluate(task, rollout); the rollout is KinematicBackend.execute of the command."""
    env = DualArmAssembly() if task == "assembly" else DualArmGrasp()
    inc = smooth_increments(np.random.default_rng(seed), env.task.n_steps)
    _, ret, term, trunc, info = _run(env, inc.reshape(len(inc), -1).astype(np.float32))
    assert trunc and not term
    ro = env.last_rollout
    assert ret == float(evaluate(env.task, ro).rewards[0]) == info["reward"]
    # the same command through the episodic backend
    cmd = PoseCommand(env.task.time, ro.info["command_pos"], ro.info["command_quat"])
    ref = env.stepper.backend.execute(cmd)
    np.testing.assert_allclose(ro.ee_pos, ref.ee_pos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ro.joint_pos, ref.joint_pos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ro.object_pos, ref.object_pos, rtol=0, atol=1e-9)
    r_ref = float(evaluate(env.task, ref).rewards[0])
    assert ret == pytest.approx(r_ref, rel=1e-9)


@pytest.mark.parametrize("task", ["assembly", "grasp"])
def test_replaying_the_demonstration_mean_gets_its_reward(task: str) -> None:
    skill, _, _, prior = build_skill(LearnConfig(task=task, backend="kinematic", seed=0))
    cmd = skill.command(prior.mean[None])
    ev_ref, _ = skill.evaluate(prior.mean[None])
    inc = pose_increments(cmd.pos, cmd.quat)[0]  # (G-1, A, 6)
    env = DualArmAssembly() if task == "assembly" else DualArmGrasp()
    # the float32 action space rounds the increments: about 1e-9 m per step
    _, ret, _, trunc, info = _run(env, inc.reshape(len(inc), -1).astype(np.float32),
                                  options={"initial_pos": cmd.pos[0, 0], "initial_quat": cmd.quat[0, 0]})
    assert trunc and not info["clipped"]
    r0 = float(ev_ref.rewards[0])
    assert ret == pytest.approx(r0, rel=1e-4, abs=1e-6)
    for k, v in ev_ref.sample(0).items():
        assert info["metrics"][k] == pytest.approx(v, rel=1e-3, abs=1e-6), k


def test_ik_failure_terminates_with_the_failed_rollouts_reward() -> None:
    env = DualArmAssembly()
    env.reset(seed=0)
    push = np.zeros(12, np.float32)
    push[0] = 0.05  # arm 0 straight out along +x, 5 cm per step: leaves the workspace
    steps = 0
    while True:
        steps += 1
        _, r, term, trunc, info = env.step(push)
        if term or trunc:
            break
    assert term and not trunc and steps < env.stepper.horizon
    assert info["failed"] and "IK failed" in info["failure"]
    assert r == float(evaluate(env.task, env.last_rollout).rewards[0])
    assert env.last_rollout.failed[0] and env.last_rollout.n_samples == 1
    # without termination the failed episode runs to its time limit
    env2 = DualArmAssembly(terminate_on_failure=False)
    env2.reset(seed=0)
    n = 0
    while True:
        n += 1
        _, r2, term2, trunc2, info2 = env2.step(push)
        if term2 or trunc2:
            break
    assert trunc2 and not term2 and n == env2.stepper.horizon and info2["failed"]


def test_actions_are_clipped_to_the_box() -> None:
    env = DualArmAssembly()
    big = np.full(12, 1.0, np.float32)
    env.reset()
    *_, info = env.step(big)
    clipped_obs = env.stepper.command_pos[0, 1]
    env.reset()
    *_, info2 = env.step(env.action_space.high)
    assert info["clipped"] and not info2["clipped"]
    np.testing.assert_array_equal(clipped_obs, env.stepper.command_pos[0, 1])


def test_bad_actions_and_options_raise_clear_errors() -> None:
    env = DualArmAssembly()
    with pytest.raises(InvalidInputError, match="reset"):
        env.step(np.zeros(12))  # never reset
    env.reset()
    for bad in (np.zeros(11), np.zeros((2, 7)), "left", [np.nan] * 12, np.full(12, np.inf)):
        with pytest.raises(InvalidInputError):
            env.step(bad)
    assert env.stepper.step_index == 0  # nothing was executed
    env.step(np.zeros((2, 6)))  # (A, 6) is accepted
    for opts in ({"initial_pos": np.zeros(3)}, {"initial_quat": "up"}, {"speed": 1.0},
                 {"initial_quat": np.zeros((2, 4))}, {"initial_pos": np.full((2, 3), np.nan)}):
        with pytest.raises(InvalidInputError):
            env.reset(options=opts)
    with pytest.raises(InvalidInputError):
        env.reset(options=[1, 2])  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        DualArmAssembly(render_mode="human")
    with pytest.raises(ConfigError):
        DualArmAssembly(pos_bound=0.0)
    with pytest.raises(ConfigError):
        DualArmAssembly(backend_options={"tau": -1.0})


# --------------------------------------------------------------------------- episodic env


def test_episodic_env_executes_one_weight_vector() -> None:
    env = EpisodicProMPEnv("assembly", seed=0)
    skill, _, _, prior = build_skill(LearnConfig(task="assembly", backend="kinematic", seed=0))
    np.testing.assert_array_equal(env.prior.mean, prior.mean)
    obs, info = env.reset(seed=1)
    assert obs.shape == (1,) and obs.dtype == np.float32 and obs[0] == 0
    obs, r, term, trunc, info = env.step(prior.mean)
    ev, _ = skill.evaluate(prior.mean[None])
    assert (term, trunc) == (True, False) and obs[0] == 1
    assert r == float(ev.rewards[0]) and info["metrics"] == ev.sample(0)
    with pytest.raises(InvalidInputError):
        env.step(prior.mean)  # over
    env.reset()
    for bad in (prior.mean[:-1], np.full(env.dim, np.nan), "w", prior.mean[None]):
        with pytest.raises(InvalidInputError):
            env.step(bad)
    with pytest.raises(InvalidInputError):
        env.reset(options={"x": 1})
    with pytest.raises(ConfigError):
        EpisodicProMPEnv("assembly", bound_sigmas=0.0)
