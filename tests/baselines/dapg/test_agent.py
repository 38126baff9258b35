"""Tests of the DAPG agent (dereps.baselines.dapg.agent): CG, GAE, the demonstrations'
state-action pairs, behaviour cloning, the normalised NPG step, validation."""

from __future__ import annotations

import numpy as np
import pytest

from dereps.baselines.dapg import DAPG, DAPGConfig, cg_solve, demo_state_actions, gae
from dereps.errors import ConfigError, InvalidInputError

from .builders import DEMOS, TASK, make_agent


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cg_solves_an_spd_system(seed: int) -> None:
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((12, 12))
    H = A @ A.T + 0.5 * np.eye(12)
    b = rng.standard_normal(12)
    ref = np.linalg.solve(H, b)
    x = cg_solve(lambda v: H @ v, b, iters=60, residual_tol=1e-28)
    np.testing.assert_allclose(x, ref, rtol=1e-8, atol=1e-10)
    # mjrl's warm start x0 = b reaches the same solution
    x2 = cg_solve(lambda v: H @ v, b, x0=b.copy(), iters=60, residual_tol=1e-28)
    np.testing.assert_allclose(x2, ref, rtol=1e-8, atol=1e-10)
    # the default tolerance stops at |r|^2 < 1e-10
    x3 = cg_solve(lambda v: H @ v, b, iters=60)
    assert np.sum((H @ x3 - b) ** 2) < 1e-10
    # few iterations: not converged (the iteration count is honoured)
    assert np.linalg.norm(H @ cg_solve(lambda v: H @ v, b, iters=2) - b) > 1e-6


def test_gae_on_hand_made_values() -> None:
    r = np.array([[0.0, 0.0, 1.0]])
    v = np.array([[0.5, 0.2, 0.7]])
    adv, ret = gae(r, v, gamma=0.9, lam=0.8)
    # deltas: -0.32, 0.43, 0.3; A_t = delta_t + 0.72 A_{t+1}
    np.testing.assert_allclose(adv, [[-0.32 + 0.72 * 0.646, 0.646, 0.3]], rtol=1e-12)
    np.testing.assert_allclose(ret, [[0.81, 0.9, 1.0]], rtol=1e-12)
    # lambda = 1: Monte Carlo advantages; lambda = 0: one-step TD errors
    rng = np.random.default_rng(0)
    R, V = rng.standard_normal((4, 7)), rng.standard_normal((4, 7))
    a1, g1 = gae(R, V, 0.95, 1.0)
    np.testing.assert_allclose(a1, g1 - V, rtol=1e-12, atol=1e-12)
    a0, _ = gae(R, V, 0.95, 0.0)
    np.testing.assert_allclose(a0, R + 0.95 * np.c_[V[:, 1:], np.zeros(4)] - V, rtol=1e-12)


def test_demo_state_actions_replay_the_demonstrations() -> None:
    ag = make_agent()
    M, T = len(DEMOS), TASK.n_steps - 1
    assert ag.demo_obs.shape == (M * T, ag.stepper.layout.size)
    assert ag.demo_act.shape == (M * T, 12)
    # the actions, in env units, re-executed from the same starts give the same rollout
    obs, act, ro = demo_state_actions(ag.stepper, DEMOS)
    np.testing.assert_array_equal(act.reshape(M * T, -1) / ag.scale, ag.demo_act)
    np.testing.assert_allclose(ro.ee_pos, ag.demo_rollout.ee_pos, rtol=0, atol=0)
    assert np.all(np.abs(ag.demo_act) <= 1.0)  # normalised units: within the action box


def test_behaviour_cloning_reduces_the_demo_action_loss() -> None:
    ag = make_agent(1, bc_epochs=5)
    before, after = ag.behavior_clone()  # 5 epochs of 4 minibatches on 144 pairs
    assert after < 0.9 * before  # measured 0.75
    assert after == pytest.approx(ag.bc_loss(), rel=1e-12)
    longer = make_agent(1, bc_epochs=60)
    b60, a60 = longer.behavior_clone()
    assert b60 == before and a60 < 0.3 * before  # measured 0.2
    # log_std_init="all" (the released code): the std of all demonstration actions,
    # clamped at min_log_std
    ag = make_agent(1, bc_epochs=5, log_std_init="all", min_log_std=-3.0)
    ag.behavior_clone()
    sd = np.maximum(ag.demo_act.std(axis=0), ag.config.act_scale_floor)
    np.testing.assert_allclose(ag.policy.log_std, np.clip(np.log(sd), -3.0, 1.0), rtol=1e-9)


@pytest.mark.parametrize("demo_weight", ["constant", "max_advantage"])
def test_normalised_npg_step_has_its_kl_size(demo_weight: str) -> None:
    # the released code's std (all demonstration actions, clamp -3): with the
    # demonstrations' per-step spread the Fisher matrix is too ill-conditioned for
    # 10 CG iterations to converge, and this property is about converged CG
    ag = make_agent(2, demo_weight=demo_weight, log_std_init="all", min_log_std=-3.0)
    ag.behavior_clone()
    obs, act, ev, _ = ag.run_episodes(12)
    d = ag.update(obs, act, ev.rewards)
    delta = ag.config.step_size
    # alpha^2 g.x = delta by construction; with CG (nearly) converged x.Fx = g.x,
    # so the quadratic model of the KL is delta / 2 (mjrl's kl_dist = step / 2) ...
    assert d["kl_model"] == pytest.approx(delta / 2, rel=0.1)
    # ... and the realised KL of the step agrees with it (a quadratic model of a
    # nonlinear policy: 34 % apart on the re-timed assembly)
    assert d["kl"] == pytest.approx(d["kl_model"], rel=0.4)
    assert d["demo_weight"] > 0 and ag.iteration == 1
    assert d["surr_improvement"] > 0


def test_validation() -> None:
    for kw in ({"demo_weight": "max"}, {"baseline": "quadratic"}, {"gamma": 0.0},
               {"step_size": 0.0}, {"cg_iters": 0}, {"lam_1": 1.5}, {"min_log_std": 2.0},
               {"bc_batch": 0}):
        with pytest.raises(ConfigError):
            DAPGConfig(**kw)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        DAPG(TASK, DEMOS, rng=0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        DAPG(TASK, DEMOS, {"step_size": 0.1}, rng=np.random.default_rng(0))  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError):
        DAPG(TASK, (), rng=np.random.default_rng(0))
    ag = make_agent()
    obs, act, ev, _ = ag.run_episodes(2)
    with pytest.raises(InvalidInputError):
        ag.update(obs, act[..., :6], ev.rewards)
    with pytest.raises(InvalidInputError):
        ag.update(obs, act, ev.rewards[:1])
    with pytest.raises(InvalidInputError):
        ag.update(obs, act, np.array([np.nan, 0.0]))
    with pytest.raises(InvalidInputError):
        ag.run_episodes(0)
    st = ag.get_state()
    with pytest.raises(InvalidInputError):
        ag.set_state({k: v for k, v in st.items() if k != "rng"})
    with pytest.raises(InvalidInputError):
        ag.set_state(dict(st, **{"policy.params": st["policy.params"][:-1]}))
