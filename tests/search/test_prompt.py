"""Tests of the PROMPT re-implementation (ProMP + stochastic-gradient mean search)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from dereps.atomic import npz_bytes
from dereps.errors import CheckpointError, ConfigError, InvalidInputError, NonFiniteRewardError
from dereps.search.base import Optimizer
from dereps.search.gaussian import Gaussian
from dereps.search.prompt import PROMPT, PROMPTConfig, standardise_rewards
from tests.search.test_base import QuadraticProblem, run, same_diagnostics


@pytest.fixture(scope="module")
def big() -> QuadraticProblem:
    return QuadraticProblem(D=300)


@pytest.fixture(scope="module")
def small() -> QuadraticProblem:
    return QuadraticProblem(D=30, k=5, rank=5)


def through_npz(state: dict) -> dict:
    with np.load(io.BytesIO(npz_bytes(state)), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_is_an_optimizer(small):
    assert isinstance(PROMPT(small.prior), Optimizer)


def test_improves_the_quadratic_in_300d(big):
    # budget: 60 updates of K = 40 with the defaults; measured 0.7-1.2 % of the
    # initial regret on 4 seeds
    opt = run(PROMPT(big.prior, PROMPTConfig(n_rollouts=40)), big, updates=60)
    assert big.regret(opt.mean) < 0.03 * big.regret(big.prior.mean)
    assert opt.updates == 60 and len(opt.mean_rewards) == 61


def test_adam_improves_the_quadratic_too(big):
    cfg = PROMPTConfig(n_rollouts=40, optimizer="adam", learning_rate=0.05)
    opt = run(PROMPT(big.prior, cfg), big, updates=60)
    assert big.regret(opt.mean) < 0.03 * big.regret(big.prior.mean)


def test_samples_are_the_prompt_distribution_and_antithetic(small):
    opt = PROMPT(small.prior, PROMPTConfig(n_rollouts=6, sigma0=0.5))
    W = opt.ask(np.random.default_rng(0))
    np.testing.assert_allclose(W[:3] + W[3:], np.tile(2 * opt.mean, (3, 1)), rtol=0, atol=1e-12)
    W7 = opt.ask(np.random.default_rng(0), n=7)  # odd: the last draw has no partner
    np.testing.assert_allclose(W7[:3] + W7[4:], np.tile(2 * opt.mean, (3, 1)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(opt.distribution.cov, 0.25 * small.prior.cov, rtol=1e-15)
    # many samples have the distribution's moments
    n = 40_000
    X = PROMPT(small.prior, PROMPTConfig(antithetic=False)).ask(np.random.default_rng(1), n)
    sd = np.sqrt(np.diag(small.prior.cov))
    assert np.all(np.abs(X.mean(0) - small.prior.mean) < 5 * sd / np.sqrt(n))
    np.testing.assert_allclose(
        np.cov(X.T), small.prior.cov, atol=5 * np.sqrt(2 / n) * sd.max() ** 2
    )


def test_gradient_estimate_is_the_whitened_gradient_of_a_linear_reward():
    # R(theta) = a . theta: E[A eps] = L^T a / |L^T a| for z-scored A, so one
    # SGD step with learning_rate = 1 is close to L^T a / (|L^T a| sigma).
    rng = np.random.default_rng(2)
    D = 8
    B = rng.standard_normal((D, D))
    prior = Gaussian(rng.standard_normal(D), B @ B.T / D + 0.1 * np.eye(D))
    a = rng.standard_normal(D)
    sigma = 0.7
    cfg = PROMPTConfig(
        n_rollouts=100_000,
        learning_rate=1.0,
        sigma0=sigma,
        reward_transform="zscore",
        antithetic=False,
    )
    opt = PROMPT(prior, cfg)
    W = opt.ask(rng)
    opt.tell(W, W @ a)
    m = np.linalg.solve(prior.chol, opt.mean - prior.mean)  # the whitened step
    expected = prior.chol.T @ a
    expected /= np.linalg.norm(expected) * sigma
    # SE of each component about 1 / (sigma sqrt(K)) = 0.0045
    np.testing.assert_allclose(m, expected, atol=0.03)


def test_first_adam_step_has_the_size_of_the_learning_rate(small):
    cfg = PROMPTConfig(n_rollouts=20, optimizer="adam", learning_rate=0.01)
    opt = PROMPT(small.prior, cfg)
    W = opt.ask(np.random.default_rng(3))
    opt.tell(W, small(W))
    m = np.linalg.solve(small.prior.chol, opt.mean - small.prior.mean)
    # bias-corrected first step: lr * g / (|g| + eps) = lr * sign(g)
    np.testing.assert_allclose(np.abs(m), 0.01, rtol=1e-6)


def test_prior_weight_pulls_the_mean_back_to_the_prior(small):
    cfg = PROMPTConfig(n_rollouts=10, learning_rate=0.5, prior_weight=0.2)
    opt = PROMPT(small.prior, cfg)
    st = opt.get_state()
    st["m"] = np.full(30, 1.0)
    opt.set_state(st)
    rng = np.random.default_rng(0)
    for _ in range(3):  # equal rewards: only the penalty acts, m <- (1 - lr w) m
        W = opt.ask(rng)
        opt.tell(W, np.zeros(10))
    m = np.linalg.solve(small.prior.chol, opt.mean - small.prior.mean)
    np.testing.assert_allclose(m, 0.9**3, rtol=1e-9)


def test_sigma_annealing_and_floor(small):
    cfg = PROMPTConfig(n_rollouts=4, sigma0=1.0, sigma_decay=0.5, sigma_min=0.2)
    opt = PROMPT(small.prior, cfg)
    rng = np.random.default_rng(0)
    sigmas = []
    for _ in range(4):
        W = opt.ask(rng)
        d = opt.tell(W, small(W))
        sigmas.append(opt.sigma)
        assert d.entropy == pytest.approx(opt.distribution.entropy(), rel=1e-12)
        assert d.min_eig == pytest.approx(opt.sigma**2 * small.prior.min_eigenvalue(), rel=1e-3)
    assert sigmas == [0.5, 0.25, 0.2, 0.2]
    np.testing.assert_allclose(opt.distribution.cov, 0.04 * small.prior.cov, rtol=1e-14)


def test_reward_transforms():
    R = np.array([3.0, -1.0, 10.0, 3.0, 0.5])
    for how in ("rank", "zscore"):
        A = standardise_rewards(R, how)
        assert A.mean() == pytest.approx(0, abs=1e-15)
        assert A.std() == pytest.approx(1, rel=1e-12)
        np.testing.assert_array_equal(standardise_rewards(np.full(5, 2.0), how), np.zeros(5))
    A = standardise_rewards(R, "rank")
    assert A[0] == A[3]  # ties averaged
    np.testing.assert_allclose(standardise_rewards(np.exp(R), "rank"), A, rtol=1e-15)
    np.testing.assert_allclose(
        standardise_rewards(7 * R - 2, "zscore"), standardise_rewards(R, "zscore"), rtol=1e-12
    )
    with pytest.raises(ConfigError, match="rank, zscore"):
        standardise_rewards(R, "softmax")


def test_update_is_invariant_to_monotone_reward_transforms(small):
    a, b = PROMPT(small.prior), PROMPT(small.prior)
    W = a.ask(np.random.default_rng(4))
    R = small(W)
    a.tell(W, R)
    b.tell(W, np.exp(R) * 1e-6)
    np.testing.assert_array_equal(a.mean, b.mean)


def test_same_seed_same_numbers(small):
    cfg = PROMPTConfig(n_rollouts=8)
    x, y = (run(PROMPT(small.prior, cfg), small, 5, seed=7) for _ in range(2))
    np.testing.assert_array_equal(x.mean, y.mean)
    np.testing.assert_array_equal(x.ask(np.random.default_rng(0)), y.ask(np.random.default_rng(0)))
    z = run(PROMPT(small.prior, cfg), small, 5, seed=8)
    assert not np.array_equal(x.mean, z.mean)


@pytest.mark.parametrize(
    "cfg",
    [
        PROMPTConfig(n_rollouts=8),
        PROMPTConfig(n_rollouts=8, optimizer="adam"),
        PROMPTConfig(n_rollouts=8, momentum=0.9, sigma_decay=0.9, prior_weight=0.1),
    ],
)
def test_state_round_trip_is_bitwise(small, cfg):
    opt = run(PROMPT(small.prior, cfg), small, 6, seed=3)
    clone = PROMPT(small.prior, cfg)
    clone.set_state(through_npz(opt.get_state()))
    assert (
        clone.updates == 6 and clone.mean_rewards == opt.mean_rewards and clone.sigma == opt.sigma
    )
    np.testing.assert_array_equal(clone.mean, opt.mean)
    ra, rb = np.random.default_rng(9), np.random.default_rng(9)
    for _ in range(2):
        Wa, Wb = opt.ask(ra), clone.ask(rb)
        np.testing.assert_array_equal(Wa, Wb)
        assert same_diagnostics(opt.tell(Wa, small(Wa)), clone.tell(Wb, small(Wb)))
        np.testing.assert_array_equal(opt.mean, clone.mean)
        np.testing.assert_array_equal(opt.distribution.cov, clone.distribution.cov)


def test_set_state_rejects_foreign_states(small):
    st = PROMPT(small.prior).get_state()
    with pytest.raises(CheckpointError, match="D = "):
        PROMPT(QuadraticProblem(D=31).prior).set_state(st)
    with pytest.raises(CheckpointError, match="another prior"):
        PROMPT(Gaussian(small.prior.mean + 1, small.prior.cov)).set_state(st)
    with pytest.raises(CheckpointError, match="lacks"):
        PROMPT(small.prior).set_state({"m": st["m"]})


def test_non_finite_rewards_leave_the_state_unchanged(small):
    cfg = PROMPTConfig(n_rollouts=8, optimizer="adam")
    opt = run(PROMPT(small.prior, cfg), small, 2)
    W = opt.ask(np.random.default_rng(4))
    before = opt.get_state()
    for bad in (np.nan, np.inf, -np.inf):
        R = small(W)
        R[[1, 5]] = bad
        with pytest.raises(NonFiniteRewardError) as err:
            opt.tell(W, R)
        assert err.value.indices == (1, 5)
    after = opt.get_state()
    for k in before:
        np.testing.assert_array_equal(before[k], after[k])
    assert opt.updates == 2


def test_tell_input_errors(small):
    opt = PROMPT(small.prior, PROMPTConfig(n_rollouts=8))
    W = opt.ask(np.random.default_rng(0))
    with pytest.raises(InvalidInputError, match="shape"):
        opt.tell(W[:, :4], small(W))
    with pytest.raises(InvalidInputError, match="NaN or inf"):
        opt.tell(np.where(np.arange(30) == 3, np.nan, W), small(W))
    with pytest.raises(InvalidInputError, match="n must be >= 1"):
        opt.ask(np.random.default_rng(0), n=0)
    assert opt.updates == 0
    opt.tell(W, small(W))
    assert opt.updates == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_rollouts": 1}, "integer >= 2"),
        ({"n_rollouts": 2.5}, "integer >= 2"),
        ({"learning_rate": 0.0}, "learning_rate must be finite and > 0"),
        ({"learning_rate": float("inf")}, "learning_rate must be finite and > 0"),
        ({"optimizer": "rmsprop"}, "one of sgd, adam"),
        ({"momentum": 1.0}, r"momentum must be in \[0, 1\)"),
        ({"adam_betas": (0.9, 1.0)}, r"two values in \[0, 1\)"),
        ({"adam_betas": (0.9,)}, r"two values in \[0, 1\)"),
        ({"adam_eps": 0.0}, "adam_eps must be finite and > 0"),
        ({"sigma0": -1.0}, "sigma0 must be finite and > 0"),
        ({"sigma_decay": 0.0}, r"sigma_decay must be in \(0, 1\]"),
        ({"sigma_decay": 1.5}, r"sigma_decay must be in \(0, 1\]"),
        ({"sigma_min": 2.0}, r"sigma_min must be in \[0, sigma0\] = \[0, 1.0\]"),
        ({"prior_weight": -0.1}, "prior_weight must be finite and >= 0"),
        ({"reward_transform": "softmax"}, "one of rank, zscore"),
        ({"antithetic": 1}, "True or False"),
    ],
)
def test_bad_config_raises_with_the_valid_range(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        PROMPTConfig(**kwargs)


def test_global_rng_is_not_used(small):
    outer = np.random.get_state()  # noqa: NPY002 - this test is about the legacy global RNG
    try:
        np.random.seed(7)  # noqa: NPY002
        state = np.random.get_state()  # noqa: NPY002
        run(PROMPT(small.prior, PROMPTConfig(n_rollouts=8)), small, 3)
        after = np.random.get_state()  # noqa: NPY002
        np.testing.assert_array_equal(state[1], after[1])
        assert state[2:] == after[2:]
    finally:
        np.random.set_state(outer)  # noqa: NPY002
