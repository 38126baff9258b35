"""Tests of the DAPG baseline (dereps.search.dapg).

The numerics (CG, Fisher-vector products, GAE, the normalised step) are
checked against explicit computations on small problems; the agent on a
shortened assembly task (25 grid steps instead of 100, a few
demonstrations) so that every test runs in seconds.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from dereps.bench import run_one, summarise
from dereps.errors import ConfigError, InvalidInputError
from dereps.search.dapg import (
    DAPG,
    DAPGConfig,
    DAPGResult,
    GaussianMLPPolicy,
    cg_solve,
    demo_state_actions,
    gae,
    run_dapg,
)
from dereps.skill import synthesize_demos
from dereps.tasks.reward import evaluate, metric_names
from dereps.tasks.spec import load_task

# The paper's Eq. 34 (grippers only): the property tests here are about DAPG's
# updates, not about the parts' terms of the default reward.
TASK = dataclasses.replace(load_task("assembly"), n_steps=25, reward_form="eq34")
DEMOS = synthesize_demos(TASK, np.random.default_rng(0), 6)


def _policy(seed: int = 0) -> GaussianMLPPolicy:
    rng = np.random.default_rng(seed)
    pol = GaussianMLPPolicy(3, 2, (5,), rng=rng, init_log_std=-0.5)
    # a non-trivial output scaling and larger last layer, so that every term matters
    pol.set_transformations(rng.standard_normal(3), rng.uniform(0.5, 2, 3),
                            rng.standard_normal(2), np.array([0.7, 1.6]))
    th = pol.get_flat()
    th[: pol.net.n_params] = rng.standard_normal(pol.net.n_params)
    th[pol.net.n_params:] = [-0.3, 0.4]
    pol.set_flat(th)
    return pol


def _explicit_fisher(pol: GaussianMLPPolicy, obs: np.ndarray) -> np.ndarray:
    """Mean over states of J^T diag(sigma^-2) J (J = d mu / d theta by differences); 2 I for log_std."""
    P = pol.net.n_params
    base = pol.net.params.copy()
    eps = 1e-6
    J = np.empty((obs.shape[0], pol.act_dim, P))
    for i in range(P):
        e = np.zeros(P)
        e[i] = eps
        pol.net.params = base + e
        hi = pol.mean_action(obs)
        pol.net.params = base - e
        lo = pol.mean_action(obs)
        J[:, :, i] = (hi - lo) / (2 * eps)
    pol.net.params = base
    w = np.exp(-2 * pol.log_std)
    F = np.zeros((P + pol.act_dim, P + pol.act_dim))
    F[:P, :P] = np.einsum("bai,a,baj->ij", J, w, J) / obs.shape[0]
    F[P:, P:] = 2 * np.eye(pol.act_dim)
    return F


# --------------------------------------------------------------------------- numerics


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


@pytest.mark.parametrize("seed", [0, 1])
def test_fisher_vector_product_equals_the_explicit_fisher_and_the_kl_hessian(seed: int) -> None:
    pol = _policy(seed)
    rng = np.random.default_rng(10 + seed)
    obs = rng.standard_normal((30, 3))
    F = _explicit_fisher(pol, obs)
    cache, _ = pol.forward(obs)
    for _ in range(3):
        v = rng.standard_normal(pol.n_params)
        np.testing.assert_allclose(pol.fisher_vector_product(cache, v), F @ v, rtol=1e-6,
                                   atol=1e-8 * np.abs(F @ v).max())
        # F is the Hessian of the mean KL at old = new: KL(theta + e v) = e^2 v.F v / 2 + O(e^3)
        e = 1e-4
        new = pol.copy()
        new.set_flat(pol.get_flat() + e * v)
        kl = new.mean_kl(obs, pol)
        assert kl == pytest.approx(0.5 * e**2 * v @ F @ v, rel=1e-3)


def test_cg_on_the_damped_fisher_matches_an_explicit_solve() -> None:
    pol = _policy(3)
    obs = np.random.default_rng(4).standard_normal((40, 3))
    F = _explicit_fisher(pol, obs)
    cache, _ = pol.forward(obs)
    g = np.random.default_rng(5).standard_normal(pol.n_params)
    damping = 1e-2
    x = cg_solve(lambda v: pol.fisher_vector_product(cache, v) + damping * v, g, x0=g.copy(),
                 iters=400, residual_tol=1e-24)
    ref = np.linalg.solve(F + damping * np.eye(F.shape[0]), g)
    np.testing.assert_allclose(x, ref, rtol=1e-5, atol=1e-7 * np.abs(ref).max())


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


def test_log_likelihood_gradient_matches_differences() -> None:
    pol = _policy(1)
    rng = np.random.default_rng(2)
    obs, act, w = rng.standard_normal((6, 3)), rng.standard_normal((6, 2)), rng.standard_normal(6)
    g = pol.grad_log_likelihood(obs, act, w)
    th = pol.get_flat()
    fd = np.empty_like(g)
    for i in range(th.size):
        e = np.zeros_like(th)
        e[i] = 1e-6
        pol.set_flat(th + e)
        hi = w @ pol.log_likelihood(obs, act)
        pol.set_flat(th - e)
        lo = w @ pol.log_likelihood(obs, act)
        fd[i] = (hi - lo) / 2e-6
    pol.set_flat(th)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


# --------------------------------------------------------------------------- agent


def _agent(seed: int = 0, **cfg: object) -> DAPG:
    return DAPG(TASK, DEMOS, DAPGConfig(**cfg), rng=np.random.default_rng(seed))  # type: ignore[arg-type]


def test_demo_state_actions_replay_the_demonstrations() -> None:
    ag = _agent()
    M, T = len(DEMOS), TASK.n_steps - 1
    assert ag.demo_obs.shape == (M * T, ag.stepper.layout.size)
    assert ag.demo_act.shape == (M * T, 12)
    # the actions, in env units, re-executed from the same starts give the same rollout
    obs, act, ro = demo_state_actions(ag.stepper, DEMOS)
    np.testing.assert_array_equal(act.reshape(M * T, -1) / ag.scale, ag.demo_act)
    np.testing.assert_allclose(ro.ee_pos, ag.demo_rollout.ee_pos, rtol=0, atol=0)
    assert np.all(np.abs(ag.demo_act) <= 1.0)  # normalised units: within the action box


def test_behaviour_cloning_reduces_the_demo_action_loss() -> None:
    ag = _agent(1)
    before, after = ag.behavior_clone()  # 5 epochs of 4 minibatches on 144 pairs
    assert after < 0.9 * before  # measured 0.75
    assert after == pytest.approx(ag.bc_loss(), rel=1e-12)
    longer = _agent(1, bc_epochs=60)
    b60, a60 = longer.behavior_clone()
    assert b60 == before and a60 < 0.3 * before  # measured 0.2
    # the std is set from the demonstration actions (clamped at min_log_std)
    sd = np.maximum(ag.demo_act.std(axis=0), ag.config.act_scale_floor)
    np.testing.assert_allclose(ag.policy.log_std, np.clip(np.log(sd), -3.0, 1.0), rtol=1e-9)


@pytest.mark.parametrize("demo_weight", ["constant", "max_advantage"])
def test_normalised_npg_step_has_its_kl_size(demo_weight: str) -> None:
    ag = _agent(2, demo_weight=demo_weight)
    ag.behavior_clone()
    obs, act, ev, _ = ag.run_episodes(12)
    d = ag.update(obs, act, ev.rewards)
    delta = ag.config.step_size
    # alpha^2 g.x = delta by construction; with CG (nearly) converged x.Fx = g.x,
    # so the quadratic model of the KL is delta / 2 (mjrl's kl_dist = step / 2) ...
    assert d["kl_model"] == pytest.approx(delta / 2, rel=0.1)
    # ... and the realised KL of the step agrees with it
    assert d["kl"] == pytest.approx(d["kl_model"], rel=0.25)
    assert d["demo_weight"] > 0 and ag.iteration == 1
    assert d["surr_improvement"] > 0


@pytest.mark.parametrize("seed", [0, 1])
def test_a_tiny_run_improves_its_return(seed: int) -> None:
    """8 updates of 64 episodes raise the expected return (common random numbers, 64 episodes)."""
    ag = DAPG(TASK, synthesize_demos(TASK, np.random.default_rng(0), 10), rng=np.random.default_rng(seed))
    ag.behavior_clone()

    def expected_return() -> float:
        rng, ag.rng = ag.rng, np.random.default_rng(999)
        _, _, ev, _ = ag.run_episodes(64)
        ag.rng = rng
        return float(ev.rewards.mean())

    before = expected_return()
    for _ in range(8):
        obs, act, ev, _ = ag.run_episodes(64)
        ag.update(obs, act, ev.rewards)
    after = expected_return()
    assert after > before + 0.05 * abs(before)  # measured: +10 % to +30 % on six seeds


def test_same_seed_same_numbers_and_resume_is_bitwise() -> None:
    kw = dict(n_episodes=4, demos=DEMOS)
    a = run_dapg(TASK, seed=5, n_updates=2, **kw)
    b = run_dapg(TASK, seed=5, n_updates=2, **kw)
    c = run_dapg(TASK, seed=6, n_updates=2, **kw)
    np.testing.assert_array_equal(a.mean_reward, b.mean_reward)
    np.testing.assert_array_equal(a.sample_return_mean, b.sample_return_mean)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    for k in a.state:
        np.testing.assert_array_equal(a.state[k], b.state[k])
    assert not np.array_equal(a.sample_return_mean, c.sample_return_mean)
    # one update, then one more from the checkpoint == two updates
    first = run_dapg(TASK, seed=5, n_updates=1, **kw)
    rest = run_dapg(TASK, seed=5, n_updates=1, state=first.state, **kw)
    assert rest.first_update == 1
    np.testing.assert_array_equal(rest.mean_reward, a.mean_reward[1:])
    np.testing.assert_array_equal(rest.trajectory, a.trajectory)
    for k in a.state:
        np.testing.assert_array_equal(rest.state[k], a.state[k])


def test_result_and_record_have_what_the_benchmark_needs() -> None:
    res = run_dapg(TASK, seed=0, n_updates=2, n_episodes=4, demos=DEMOS)
    assert isinstance(res, DAPGResult)
    assert res.mean_reward.shape == (3,) and res.sample_return_mean.shape == (2,)
    G = TASK.n_steps
    assert res.trajectory.shape == res.lfd_trajectory.shape == res.initial_trajectory.shape == (G, 2, 3)
    rec = res.to_record(TASK)
    needed = {"task", "backend", "method", "seed", "updates", "rollouts", "success",
              "updates_to_threshold", "metrics", "reward", "wall_s", "max_kl", "shape", "history",
              "trajectory", "initial_trajectory"}
    assert needed <= set(rec)
    assert rec["method"] == "dapg" and rec["updates"] == 2 and rec["rollouts"] == 2 * 4 + 3
    h = rec["history"]
    assert h["header"][:3] == ["update", "rollouts", "mean_reward"]
    assert {"sample_reward_mean", "sample_reward_ci95", "success"} <= set(h["header"])
    assert set(metric_names(TASK)) <= set(h["header"])
    assert len(h["rows"]) == 3 and all(len(r) == len(h["header"]) for r in h["rows"])
    assert [r[0] for r in h["rows"]] == [0, 1, 2]
    iu = h["header"].index("mean_reward")
    np.testing.assert_array_equal([r[iu] for r in h["rows"]], res.mean_reward)
    assert rec["metrics"] == res.final_metrics and set(rec["metrics"]) == set(metric_names(TASK))
    assert {"mahalanobis", "shape_distance_m", "projection_rms_m"} <= set(rec["shape"])
    assert rec["max_kl"] == max(d["kl"] for d in res.diagnostics)
    # JSON-able with the benchmark's converter, and summarised like the REPS runs
    text = json.dumps(rec, default=lambda x: x.tolist() if isinstance(x, np.ndarray) else x.item())
    back = json.loads(text)
    s = summarise([back], max_updates=2)
    assert s["success_rate"] in (0.0, 1.0) and s["shape_distance_median"] is not None
    with pytest.raises(InvalidInputError):
        res.to_record(load_task("grasp"))


def test_bench_runs_dapg_end_to_end() -> None:
    spec = {"method": "dapg", "task": "assembly", "backend": "kinematic", "seed": 0,
            "max_updates": 1, "rollouts": 3, "kl_bound": 0.5}
    rec = run_one(spec)
    assert rec["method"] == "dapg" and rec["updates"] <= 1 and rec["task"] == "assembly"
    assert np.asarray(rec["trajectory"]).shape == (load_task("assembly").n_steps, 2, 3)
    # the record's final reward is the task reward of the final mean-action episode
    assert np.isfinite(rec["reward"])
    with pytest.raises(ConfigError):
        run_one(dict(spec, backend="mujoco"))


def test_final_reward_is_the_evaluation_of_the_final_policy() -> None:
    res = run_dapg(TASK, seed=1, n_updates=1, n_episodes=3, demos=DEMOS)
    ag = DAPG(TASK, DEMOS, rng=np.random.default_rng(0))
    ag.set_state(res.state)
    _, _, ev, ro = ag.run_episodes(1, deterministic=True)
    assert float(ev.rewards[0]) == res.final_reward
    assert float(evaluate(TASK, ro).rewards[0]) == res.final_reward
    np.testing.assert_array_equal(ro.info["command_pos"][0], res.trajectory)


def test_validation() -> None:
    for kw in ({"demo_weight": "max"}, {"baseline": "quadratic"}, {"gamma": 0.0},
               {"step_size": 0.0}, {"cg_iters": 0}, {"lam_1": 1.5}, {"min_log_std": 2.0},
               {"bc_batch": 0}):
        with pytest.raises(ConfigError):
            DAPGConfig(**kw)  # type: ignore[arg-type]
    for kw in ({"seed": -1}, {"n_updates": -1}, {"n_episodes": 1}, {"seed": 1.5}):
        args = {"seed": 0, "n_updates": 0, **kw}
        with pytest.raises(ConfigError):
            run_dapg(TASK, demos=DEMOS, **args)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        DAPG(TASK, DEMOS, rng=0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        DAPG(TASK, DEMOS, {"step_size": 0.1}, rng=np.random.default_rng(0))  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError):
        DAPG(TASK, (), rng=np.random.default_rng(0))
    ag = _agent()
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
