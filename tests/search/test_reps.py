"""Tests of dereps.search.reps: the sample dual (Eqs. 22-25) and the update (Eqs. 26-29)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from dereps.errors import ConfigError, DerepsError, InvalidInputError, NonFiniteRewardError
from dereps.promp import GaussianBasis, ProMP
from dereps.search import REPS, Gaussian, REPSConfig, dual, solve_dual
from tests.search.reference import (
    kl_uniform,
    lowrank_prior,
    reference_weights,
    weighted_cov,
)

EPS = 0.5


def reward_sets(rng: np.random.Generator):
    """Reward vectors of various shapes and sizes, finite."""
    out = []
    for K in (5, 20, 100, 300):
        out.append(rng.standard_normal(K))
        out.append(rng.exponential(size=K))
        out.append(-rng.exponential(size=K) * 1e-6)  # tiny, m^2-like rewards
        out.append(rng.standard_cauchy(K))  # heavy tails
        out.append(np.round(rng.standard_normal(K), 1))  # many ties
        r = rng.standard_normal(K)
        r[0] = 50.0  # one outlier
        out.append(r)
    return out


# ---------------------------------------------------------------- the dual
def test_dual_matches_formula_and_fd_gradient():
    rng = np.random.default_rng(0)
    R = rng.standard_normal(50)
    r = R - R.max()
    for eta in (0.05, 0.3, 1.0, 5.0, 40.0):
        g, dg = dual(eta, r, EPS)
        g_ref = eta * EPS + eta * np.log(np.mean(np.exp(r / eta)))  # docs/paper-notes.md Eq. 22
        assert g == pytest.approx(g_ref, rel=1e-12)
        h = 1e-5 * eta
        fd = (dual(eta + h, r, EPS)[0] - dual(eta - h, r, EPS)[0]) / (2 * h)
        assert dg == pytest.approx(fd, rel=1e-6, abs=1e-9)
        # g'(eta) = eps - KL(m(eta) || uniform)
        m = np.exp(r / eta) / np.exp(r / eta).sum()
        assert dg == pytest.approx(EPS - kl_uniform(m), abs=1e-12)


def test_solve_dual_weights_kl_and_active_constraint():
    rng = np.random.default_rng(1)
    for R in reward_sets(rng):
        for eps in (0.1, 0.5, 1.0):
            eta, m, kl = solve_dual(R, eps)
            assert np.all(np.isfinite(m)) and np.all(m >= 0)
            assert m.sum() == pytest.approx(1.0, abs=1e-12)
            assert kl == pytest.approx(kl_uniform(m), abs=1e-12)
            assert kl <= eps + 1e-6
            # the independent reference (root of KL = eps on raw rewards)
            np.testing.assert_allclose(m, reference_weights(R, eps), atol=1e-7)
            ties = np.sum(R == R.max())
            if np.log(R.size / ties) > eps + 1e-6:  # the constraint can be active
                assert kl == pytest.approx(eps, abs=1e-6)
                # eta* is an interior minimum of the dual (on standardised rewards)
                r = (R - R.max()) / R.std()
                g = dual(eta, r, eps)[0]
                for f in (0.99, 1.01):
                    assert g <= dual(eta * f, r, eps)[0] + 1e-12 * abs(g)


def test_solve_dual_ties_that_make_the_bound_inactive():
    R = np.zeros(100)
    R[:30] = -1.0  # 70 ties at the max: KL can be at most log(100/70) = 0.357 < 0.5
    eta, m, kl = solve_dual(R, 0.5)
    np.testing.assert_allclose(m, np.r_[np.zeros(30), np.full(70, 1 / 70)], atol=1e-12)
    assert kl == pytest.approx(np.log(100 / 70), abs=1e-9)


def test_warm_start_does_not_change_the_solution():
    rng = np.random.default_rng(2)
    for R in reward_sets(rng)[::3]:
        eta_ref, m_ref, _ = solve_dual(R, EPS)
        for eta0 in (1e-9, 1e-3, 0.1, 10.0, 1e4, 1e9):
            eta, m, kl = solve_dual(R, EPS, eta0=eta0)
            np.testing.assert_allclose(m, m_ref, atol=1e-8)
            assert kl <= EPS + 1e-6


def test_constant_rewards_give_uniform_weights():
    for R in (np.zeros(10), np.full(100, 3.7), np.full(7, -1e30)):
        eta, m, kl = solve_dual(R, EPS)
        np.testing.assert_array_equal(m, np.full(R.size, 1 / R.size))
        assert kl == 0.0 and np.isfinite(eta)
    # and the REPS update is then the plain sample mean / unbiased covariance
    rng = np.random.default_rng(3)
    prior = Gaussian(np.zeros(4), np.eye(4))
    s = REPS(prior, REPSConfig(EPS, 20))
    X = s.ask(rng)
    s.tell(X, np.full(20, 2.0))
    np.testing.assert_allclose(s.mean, X.mean(0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(s.distribution.cov, np.cov(X.T) + 1e-4 * np.eye(4), rtol=1e-10)


@pytest.mark.parametrize("scale", [1e-200, 1e200])
def test_solve_dual_any_reward_scale(scale):
    # The docstring promises "any scale": a naive R.std() under/overflows
    # beyond ~1e+-154, which would make the update silently uniform.
    R = np.random.default_rng(4).standard_normal(100)
    _, m_ref, _ = solve_dual(R, EPS)
    _, m, kl = solve_dual(R * scale, EPS)
    np.testing.assert_allclose(m, m_ref, atol=1e-9)
    assert kl == pytest.approx(EPS, abs=1e-6)


# ------------------------------------------------------------- the update
def make_search(seed: int = 0, D: int = 30, config: REPSConfig | None = None):
    mu, S, W = lowrank_prior(np.random.default_rng(seed), D)
    return REPS(Gaussian(mu, S), config or REPSConfig(EPS, 100), W), W


def quad_reward(X: np.ndarray) -> np.ndarray:
    return -np.sum((X[..., :5] - 1.0) ** 2, axis=-1)


def test_update_keeps_covariance_symmetric_pd_and_reports_kl():
    s, _ = make_search(0)
    rng = np.random.default_rng(5)
    for _ in range(15):
        X = s.ask(rng)
        diag = s.tell(X, quad_reward(X))
        s.tell_mean(float(quad_reward(s.mean)))
        C = s.distribution.cov
        np.testing.assert_array_equal(C, C.T)
        assert np.linalg.eigvalsh(C)[0] > 0
        np.testing.assert_allclose(s.distribution.chol @ s.distribution.chol.T, C, rtol=1e-9,
                                   atol=1e-14)
        assert diag.kl <= EPS + 1e-6
        assert 1.0 <= diag.ess <= 100.0
    assert s.updates == 15


def test_update_is_invariant_to_positive_affine_reward_transforms():
    rng = np.random.default_rng(6)
    for a, b in ((1e-6, 0.0), (3.0, -1e3), (1e6, 7.0), (1.0, 1e5)):
        s1, _ = make_search(1)
        s2, _ = make_search(1)
        X = s1.ask(rng)
        R = quad_reward(X)
        s1.tell(X, R)
        s2.tell(X, a * R + b)
        m1, m2 = s1.mean, s2.mean
        C1, C2 = s1.distribution.cov, s2.distribution.cov
        assert np.linalg.norm(m1 - m2) <= 1e-8 * np.linalg.norm(m1)
        assert np.linalg.norm(C1 - C2) <= 1e-8 * np.linalg.norm(C1)
    # a negative factor is not invariant (the update really uses the rewards)
    s3, _ = make_search(1)
    s3.tell(X, -R)
    assert np.linalg.norm(s3.mean - s1.mean) > 1e-3 * np.linalg.norm(s1.mean - X.mean(0))


def test_non_finite_reward_raises_and_leaves_distribution_unchanged():
    s, _ = make_search(2, config=REPSConfig.dereps())
    rng = np.random.default_rng(7)
    s.tell_mean(0.0)
    before = copy.deepcopy(s.get_state())
    dist = s.distribution
    X = s.ask(rng)
    for bad in (np.nan, np.inf, -np.inf):
        R = quad_reward(X)
        R[3] = bad
        R[71] = np.nan
        with pytest.raises(NonFiniteRewardError) as exc:
            s.tell(X, R)
        assert exc.value.indices == (3, 71)
        assert "3" in str(exc.value) and "71" in str(exc.value)
        assert isinstance(exc.value, DerepsError)
        assert s.distribution is dist and s.updates == 0
        after = s.get_state()
        assert set(after) == set(before)
        for k in before:
            np.testing.assert_array_equal(after[k], before[k])
    with pytest.raises(NonFiniteRewardError):
        s.tell_mean(np.nan)
    s.tell(X, quad_reward(X))  # a valid update still works afterwards
    assert s.updates == 1


def test_bad_samples_and_shapes_raise():
    s, _ = make_search(3)
    X = s.ask(np.random.default_rng(8))
    with pytest.raises(InvalidInputError):
        s.tell(X[:, :-1], quad_reward(X))
    with pytest.raises(InvalidInputError):
        s.tell(X, quad_reward(X)[:-1])
    Xn = X.copy()
    Xn[0, 0] = np.nan
    with pytest.raises(InvalidInputError):
        s.tell(Xn, quad_reward(X))
    assert s.updates == 0


@pytest.mark.parametrize("eps", [0.0, -0.1, np.log(100), 5.0, np.nan, np.inf])
def test_kl_bound_out_of_range_raises_config_error(eps):
    with pytest.raises(ConfigError):
        REPSConfig(kl_bound=eps, n_rollouts=100)


def test_other_config_errors():
    with pytest.raises(ConfigError):
        REPSConfig(n_rollouts=1)
    with pytest.raises(ConfigError):
        REPSConfig(cov_floor=-1e-3)
    # fewer samples than configured: eps must still be below log K
    s = REPS(Gaussian.isotropic(np.zeros(3), 1.0), REPSConfig(kl_bound=1.0, n_rollouts=100))
    X = np.random.default_rng(0).standard_normal((2, 3))
    with pytest.raises(ConfigError):
        s.tell(X, np.array([0.0, 1.0]))  # log 2 = 0.69 < 1.0


def test_inputs_not_mutated_nor_aliased():
    mu, S, W = lowrank_prior(np.random.default_rng(9), 12)
    cfg = REPSConfig.dereps()
    W_in = W.copy()
    s = REPS(Gaussian(mu, S), cfg, W_in)
    X = s.ask(np.random.default_rng(10))
    R = quad_reward(X)
    Xc, Rc = X.copy(), R.copy()
    s.tell(X, R)
    np.testing.assert_array_equal(X, Xc)
    np.testing.assert_array_equal(R, Rc)
    np.testing.assert_array_equal(W_in, W)


def test_demo_weights_are_copied_not_aliased():
    mu, S, W = lowrank_prior(np.random.default_rng(9), 12)
    W_in = W.copy()
    s = REPS(Gaussian(mu, S), REPSConfig.dereps(), W_in)
    # the search must hold its own copy of the demonstration weights: mutating
    # the caller's array afterwards must not change the experience buffer
    # (a view kept by ExperienceBuffer.empty would)
    W_in[:] = 0.0
    np.testing.assert_array_equal(s.buffer.demos, W)


# -------------------------------------------------------- Eqs. 26-29 exactly
def test_eq26_weighted_least_squares_equals_weighted_mean():
    """Eq. 26-27 built explicitly: (phi^T M phi + gamma I)^-1 phi^T M Q with the
    (G n K x N n) stack of Psi and trajectories exactly Psi Omega_k."""
    rng = np.random.default_rng(11)
    n, N, G, K = 2, 8, 40, 12
    basis = GaussianBasis(N)
    z = np.linspace(0, 1, G)
    demos = []
    for _ in range(6):
        t = np.linspace(0, 1.0, 50)
        demos.append((t, np.stack([np.sin(3 * t + rng.normal(0, 0.2)),
                                   np.cos(2 * t) + rng.normal(0, 0.1)], -1)))
    promp = ProMP.fit(demos, basis=basis)
    s = REPS(Gaussian(promp.mean, promp.cov), REPSConfig(EPS, K))
    Omega = s.ask(rng)  # (K, N n)
    pos, _ = promp.trajectories(Omega, z)  # (K, G, n)
    R = -np.sum((pos[:, G // 2] - np.array([0.3, 0.8])) ** 2, axis=-1)
    s.tell(Omega, R)
    # Psi: (G n, N n), positions of DoF d at phase g in row g * n + d
    phi, _ = basis(z)
    Psi = np.zeros((G * n, N * n))
    for d in range(n):
        Psi[d::n, d * N : (d + 1) * N] = phi
    np.testing.assert_allclose((Psi @ Omega.T).T, pos.reshape(K, -1), atol=1e-12)
    m = reference_weights(R, EPS)
    Phi = np.vstack([Psi] * K)  # (G n K, N n)
    Q = np.concatenate([Psi @ Omega[k] for k in range(K)])  # (G n K,)
    Mdiag = np.repeat(m, G * n)  # Eq. 27: D_k = m_k I_{Gn}
    A = Phi.T @ (Mdiag[:, None] * Phi) + 1e-12 * np.eye(N * n)
    mu_wls = np.linalg.solve(A, Phi.T @ (Mdiag * Q))  # Eq. 26
    np.testing.assert_allclose(s.mean, mu_wls, rtol=1e-6, atol=1e-6 * np.abs(mu_wls).max())
    np.testing.assert_allclose(s.mean, m @ Omega, rtol=1e-7, atol=1e-9)


def test_eq28_29_unbiased_weighted_covariance_plus_floor():
    for floor in (1e-4, 0.0, 1e-2):
        mu, S, W = lowrank_prior(np.random.default_rng(12), 20)
        prior = Gaussian(mu, S)
        s = REPS(prior, REPSConfig(EPS, 100, cov_floor=floor))
        X = s.ask(np.random.default_rng(13))
        R = quad_reward(X)
        s.tell(X, R)
        m = reference_weights(R, EPS)
        ref = weighted_cov(X, m) + floor * np.diag(np.diag(S))
        np.testing.assert_allclose(s.distribution.cov, ref, rtol=1e-6,
                                   atol=1e-8 * np.abs(ref).max())
        # the biased normaliser (f = 1) would be visibly different
        f = 1 - np.sum(m**2)
        assert f < 0.99


# ------------------------------------------------------------ checkpoints
@pytest.mark.parametrize("config", [REPSConfig(EPS, 100), REPSConfig.dereps()],
                         ids=["standard", "dereps"])
@pytest.mark.parametrize("pending", [False, True], ids=["after_tell_mean", "before_tell_mean"])
def test_get_set_state_round_trip_is_bitwise(config, pending):
    mu, S, W = lowrank_prior(np.random.default_rng(14), 25)
    prior = Gaussian(mu, S)
    rng = np.random.default_rng(15)
    a = REPS(prior, config, W)
    a.tell_mean(float(quad_reward(a.mean)))
    for u in range(6):
        X = a.ask(rng)
        a.tell(X, quad_reward(X))
        if pending and u == 5:
            break
        # a noisy mean reward, so that revisiting also rejects sometimes
        a.tell_mean(float(quad_reward(a.mean)) + rng.normal(0, 0.5))
    st = copy.deepcopy(a.get_state())
    rng_b = copy.deepcopy(rng)
    b = REPS(prior, config, W)
    b.set_state(st)

    def step(s: REPS, r: np.random.Generator) -> None:
        if pending:
            s.tell_mean(float(quad_reward(s.mean)) - 1.0)  # rejected with revisiting
        X = s.ask(r)
        s.tell(X, quad_reward(X))
        s.tell_mean(float(quad_reward(s.mean)))

    step(a, rng)
    step(b, rng_b)
    sa, sb = a.get_state(), b.get_state()
    assert set(sa) == set(sb)
    for k in sa:
        assert np.array_equal(sa[k], sb[k]), k
    np.testing.assert_array_equal(a.distribution.chol, b.distribution.chol)
    assert a.mean_rewards == b.mean_rewards
    # the saved state holds copies
    st2 = a.get_state()
    st2["mean"][:] = 0.0
    assert np.any(a.mean != 0.0)
