"""DAPG as its authors run it (issue 29, item 3): the behaviour-cloned start against the
demonstrations' replay, exploration from the demonstrations' per-step spread, the
shaped per-step reward, hand_dapg's batch size (dereps.baselines.dapg)."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest

from dereps.baselines.dapg import DAPG, DAPGConfig, run_dapg
from dereps.baselines.dapg.agent import per_step_action_std
from dereps.baselines.dapg.reward import (
    dense_distances,
    next_targets,
    shaped_rewards,
    terminal_rewards,
)
from dereps.errors import ConfigError, InvalidInputError
from dereps.skill import synthesize_demos
from dereps.tasks.reward import evaluate
from dereps.tasks.spec import load_task
from tests.baselines.dapg.builders import DEMOS, TASK, make_agent

ASSEMBLY = load_task("assembly")


# --------------------------------------------------------------------------- start and BC


def test_bc_start_reproduces_the_demonstrations_replay() -> None:
    """The BC policy's mean-action episode picks the parts up, as the demonstrations do.

    The full assembly (30 demonstrations, 124 control steps) with a tuning seed:
    the BC start's grip error lies within 5 mm of the replay's median (the
    replay's own inter-quartile range is a few mm wide), and both parts are
    carried (the parts end within 5 cm of where the docking points put them;
    a part left on the table is 34 cm off).
    """
    root = np.random.default_rng(0)
    demos = synthesize_demos(ASSEMBLY, np.random.default_rng(root.integers(2**63)))
    ag = DAPG(ASSEMBLY, demos, rng=np.random.default_rng(root.integers(2**63)))
    replay = evaluate(ASSEMBLY, ag.demo_rollout)
    ag.behavior_clone()
    _, _, ev, ro = ag.run_episodes(1, deterministic=True)
    assert not ro.failed[0]
    grip = float(ev.metrics["grip_error_m"][0])
    assert grip <= float(np.median(replay.metrics["grip_error_m"])) + 5e-3
    assert float(ev.metrics["object_error_m"][0]) < 0.05
    # the same policy from the demonstrations' own starts (the replay's starts)
    p0, q0 = ag.demo_rollout.info["command_pos"][:, 0], ag.demo_rollout.info["command_quat"][:, 0]
    _, _, ev2, _ = ag.run_episodes(len(demos), deterministic=True, start_pos=p0, start_quat=q0)
    assert np.median(ev2.metrics["grip_error_m"]) <= np.median(replay.metrics["grip_error_m"]) + 1e-2


def test_episodes_start_where_the_demonstrations_start_on_average() -> None:
    ag = make_agent(0)
    _, _, _, ro = ag.run_episodes(2, deterministic=True)
    first = ag.demo_rollout.info["command_pos"][:, 0]
    np.testing.assert_allclose(ag.start_pos, first.mean(axis=0), rtol=0, atol=1e-15)
    np.testing.assert_allclose(ro.info["command_pos"][:, 0], np.broadcast_to(ag.start_pos, (2, 2, 3)),
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(ag.start_quat, axis=-1), 1.0, rtol=1e-12)
    rig = make_agent(0, start="rig")
    p, q = rig.stepper.rig.initial_tcp()
    _, _, _, ro = rig.run_episodes(1, deterministic=True)
    np.testing.assert_allclose(ro.info["command_pos"][0, 0], p, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(rig.start_quat, q)


def test_policy_input_is_the_phase_and_its_basis() -> None:
    ag = make_agent(0)
    obs = ag.demo_obs[:7]
    x = ag.policy_input(obs)
    z = obs[:, ag.stepper.layout.slices()["phase"]][:, 0]
    assert x.shape == (7, 1 + 30)
    np.testing.assert_array_equal(x[:, 0], z)
    np.testing.assert_allclose(x[:, 1:], np.exp(-((z[:, None] - np.linspace(-0.05, 1.05, 30)) ** 2)
                                                / (2 * (1.1 / 29) ** 2)), rtol=1e-12)
    full = make_agent(0, policy_input="state", phase_basis=0)
    np.testing.assert_array_equal(full.policy_input(obs), obs)  # mjrl's input
    assert full.policy.obs_dim == obs.shape[1]
    with pytest.raises(InvalidInputError):
        ag.policy_input(obs[:, :5])


# --------------------------------------------------------------------------- exploration


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_per_step_spread_ignores_the_mean_action_along_the_skill(seed: int) -> None:
    rng = np.random.default_rng(seed)
    M, T, n = 9, 15, 4
    noise = rng.standard_normal((M, T, n)) * rng.uniform(0.1, 2.0, n)
    trend = np.cumsum(rng.standard_normal((1, T, n)), axis=1) * 5.0  # the same for every demo
    sd = per_step_action_std(noise + trend)
    # sqrt of the mean over steps of the variance across the demonstrations
    want = np.sqrt(np.mean([np.var(noise[:, t], axis=0) for t in range(T)], axis=0))
    np.testing.assert_allclose(sd, want, rtol=1e-12)
    np.testing.assert_allclose(sd, per_step_action_std(noise), rtol=1e-9)
    # the spread of all actions counts the trend: larger
    assert np.all((noise + trend).reshape(-1, n).std(axis=0) > sd)
    with pytest.raises(InvalidInputError):
        per_step_action_std(noise[:1])


def test_log_std_starts_at_the_demonstrations_per_step_spread() -> None:
    ag = make_agent(3)
    ag.behavior_clone()
    M, T = len(DEMOS), TASK.n_steps - 1
    acts = ag.demo_act.reshape(M, T, -1)
    sd = np.maximum(per_step_action_std(acts), ag.config.act_scale_floor)
    np.testing.assert_allclose(ag.policy.log_std, np.log(sd + 1e-12), rtol=1e-12)
    assert np.all(ag.policy.log_std > ag.config.min_log_std)  # not clamped
    assert np.all(sd < acts.reshape(M * T, -1).std(axis=0))  # smaller than the spread of all
    # the released code's choice, kept for comparison
    rel = make_agent(3, log_std_init="all", min_log_std=-3.0)
    rel.behavior_clone()
    np.testing.assert_allclose(rel.policy.log_std,
                               np.clip(np.log(rel.policy.out_scale + 1e-12), -3.0, 1.0), rtol=1e-12)


# --------------------------------------------------------------------------- per-step reward


def test_next_targets_of_the_assembly() -> None:
    t = np.array([0.0, 1.0, 2.0, 2.04, 4.4, 4.44, 5.0])
    pos, active = next_targets(ASSEMBLY, t)
    grip = {p.arm: p.pos for p in ASSEMBLY.targets if p.label == "grip"}
    dock = {p.arm: p.pos for p in ASSEMBLY.targets if p.label == "dock"}
    for a in (0, 1):
        for i in (0, 1, 2):  # up to and at t1: the grip point
            np.testing.assert_array_equal(pos[i, a], grip[a])
        for i in (3, 4):  # after t1, up to and at t2: the docking point
            np.testing.assert_array_equal(pos[i, a], dock[a])
    np.testing.assert_array_equal(active, [[True, True]] * 5 + [[False, False]] * 2)
    np.testing.assert_array_equal(pos[5:], 0.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_shaped_return_is_the_task_reward_minus_the_weighted_distances(seed: int) -> None:
    ag = make_agent(seed)
    ag.behavior_clone()
    _, _, ev, ro = ag.run_episodes(3)
    w = 7.5
    r = shaped_rewards(TASK, ro, ev.rewards, w)
    T = TASK.n_steps - 1
    assert r.shape == (3, T)
    # the documented formula, by explicit loops
    d = np.zeros((3, T))
    for g in range(T):
        t = TASK.time[g + 1]
        for a in range(TASK.n_arms):
            mine = sorted((p for p in TASK.targets if p.arm == a and p.time >= t - 1e-9),
                          key=lambda p: p.time)
            if mine:
                d[:, g] += np.linalg.norm(ro.ee_pos[:, g + 1, a] - mine[0].pos, axis=-1)
    np.testing.assert_allclose(dense_distances(TASK, ro), d, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(r[:, :-1], -w * d[:, :-1], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(r.sum(axis=1), ev.rewards - w * d.sum(axis=1), rtol=1e-12)
    # the agent's step rewards: shaped by default, terminal-only on request
    np.testing.assert_allclose(ag.step_rewards(ro, ev), shaped_rewards(TASK, ro, ev.rewards, 10.0),
                               rtol=0, atol=0)
    term = make_agent(seed, reward="terminal").step_rewards(ro, ev)
    np.testing.assert_array_equal(term[:, -1], ev.rewards)
    np.testing.assert_array_equal(term[:, :-1], 0.0)
    # w_d = 0 is the terminal-only reward
    np.testing.assert_array_equal(shaped_rewards(TASK, ro, ev.rewards, 0.0), term)


def test_the_terminal_update_is_the_default_of_update() -> None:
    a, b = make_agent(4, reward="terminal"), make_agent(4, reward="terminal")
    a.behavior_clone()
    obs, act, ev, ro = a.run_episodes(4)
    b.set_state(a.get_state())  # the same policy, baseline and random stream
    da = a.update(obs, act, ev.rewards)
    db = b.update(obs, act, ev.rewards, b.step_rewards(ro, ev))
    assert da == db
    np.testing.assert_array_equal(a.policy.get_flat(), b.policy.get_flat())
    with pytest.raises(InvalidInputError):
        b.update(obs, act, ev.rewards, np.zeros((4, 3)))
    with pytest.raises(InvalidInputError):
        terminal_rewards(np.array([[1.0]]), 3)
    with pytest.raises(InvalidInputError):
        shaped_rewards(TASK, ro, ev.rewards, -1.0)
    with pytest.raises(InvalidInputError):
        shaped_rewards(TASK, ro, ev.rewards[:2], 1.0)


def test_non_finite_distances_take_the_worst_of_their_step() -> None:
    ag = make_agent(0)
    _, _, _, ro = ag.run_episodes(3, deterministic=True)
    ee = ro.ee_pos.copy()
    ee[1, 5:, 0] += np.array([0.1, 0.0, 0.0])
    ee[2, 5:] = np.nan
    bad = dataclasses.replace(ro, ee_pos=ee)
    d = dense_distances(TASK, bad)
    assert np.all(np.isfinite(d))
    np.testing.assert_array_equal(d[2, 4:], np.max(d[:2, 4:], axis=0))


# --------------------------------------------------------------------------- batch, config


def test_hand_dapg_batch_and_released_switches() -> None:
    assert inspect.signature(run_dapg).parameters["n_episodes"].default == 200  # rl_num_traj
    c = DAPGConfig()
    assert (c.reward, c.log_std_init, c.start, c.policy_input) == (
        "shaped", "per_step", "demos", "phase")
    for kw in ({"reward": "dense"}, {"log_std_init": "demo"}, {"start": "zero"},
               {"policy_input": "joints"}, {"phase_basis": 1}, {"phase_basis": -2},
               {"phase_basis": 2.0}, {"dense_weight": -1.0}, {"dense_weight": float("nan")},
               {"dense_weight": "1"}):
        with pytest.raises(ConfigError):
            DAPGConfig(**kw)  # type: ignore[arg-type]


def test_a_terminal_reward_run_records_the_task_reward() -> None:
    res = run_dapg(TASK, seed=2, n_updates=1, n_episodes=3, demos=DEMOS,
                   config=DAPGConfig(reward="terminal"))
    shaped = run_dapg(TASK, seed=2, n_updates=1, n_episodes=3, demos=DEMOS)
    # the same BC start and the same sampled episodes; the reward only shapes the update
    np.testing.assert_array_equal(res.mean_reward[0], shaped.mean_reward[0])
    np.testing.assert_array_equal(res.sample_return_mean, shaped.sample_return_mean)
    assert res.diagnostics[0]["sample_step_return_mean"] == pytest.approx(
        res.diagnostics[0]["sample_return_mean"], rel=1e-12)
    assert (shaped.diagnostics[0]["sample_step_return_mean"]
            < shaped.diagnostics[0]["sample_return_mean"])
    assert not np.array_equal(res.state["policy.params"], shaped.state["policy.params"])


def test_the_record_carries_the_replay_it_is_measured_against() -> None:
    res = run_dapg(TASK, seed=1, n_updates=0, n_episodes=2, demos=DEMOS)
    ag = DAPG(TASK, DEMOS, rng=np.random.default_rng(0))
    replay = evaluate(TASK, ag.demo_rollout)
    rec = res.to_record(TASK)
    assert rec["replay_metrics"] == res.replay_metrics
    for k, v in replay.metrics.items():
        assert res.replay_metrics[k] == float(np.median(v))
    assert res.replay_metrics["success_rate"] == float(np.mean(replay.success))


def test_fisher_normalised_step_keeps_the_kl_model_at_half_delta() -> None:
    """With the demonstrations' per-step spread 10 CG iterations do not converge: mjrl's
    ``alpha^2 g.x = delta`` then overshoots delta / 2, the Fisher normalisation does not."""
    kl = {}
    for norm in ("gx", "fisher"):
        ag = make_agent(2, step_normalisation=norm)
        ag.behavior_clone()
        obs, act, ev, ro = ag.run_episodes(12)
        kl[norm] = ag.update(obs, act, ev.rewards, ag.step_rewards(ro, ev))["kl_model"]
    delta = DAPGConfig().step_size
    assert kl["fisher"] == pytest.approx(delta / 2, rel=1e-9)
    assert kl["gx"] > 1.2 * delta / 2  # measured 1.7x on this tiny task
    with pytest.raises(ConfigError):
        DAPGConfig(step_normalisation="kl")
