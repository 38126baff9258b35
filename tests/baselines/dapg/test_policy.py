"""Tests of the Gaussian MLP policy (dereps.baselines.dapg.policy): the Fisher-vector
product against an explicit Fisher matrix, the log-likelihood gradient against differences."""

from __future__ import annotations

import numpy as np
import pytest

from dereps.baselines.dapg import GaussianMLPPolicy, cg_solve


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
