"""Independent reference implementations for the REPS tests.

Nothing here calls dereps.search: the REPS weights are found by a bracketed
root solve of ``KL(m(eta) || uniform) = eps`` on the *raw* rewards (the
stationarity condition ``g'(eta) = 0`` of the sample dual, docs/paper-notes.md Eq. 22),
not by the package's L-BFGS-B on standardised rewards.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize


def weights_at(R: np.ndarray, eta: float) -> np.ndarray:
    """``m_k = exp((r_k - max r) / eta)`` normalised (Eq. 25, standard form)."""
    a = (R - R.max()) / eta
    w = np.exp(a - a.max())
    return w / w.sum()


def kl_uniform(m: np.ndarray) -> float:
    nz = m > 0
    return float(np.sum(m[nz] * np.log(m.size * m[nz])))


def reference_weights(R, eps: float) -> np.ndarray:
    """The normalised episodic-REPS weights for rewards ``R`` and KL bound ``eps``."""
    R = np.asarray(R, dtype=float)
    K = R.size
    spread = float(R.max() - R.min())
    if spread == 0.0:
        return np.full(K, 1.0 / K)
    ties = R == R.max()
    if np.log(K / ties.sum()) <= eps:  # the bound cannot be active: eta -> 0
        return ties / ties.sum()
    x = optimize.brentq(
        lambda x: kl_uniform(weights_at(R, float(np.exp(x)))) - eps,
        np.log(spread) - 40,
        np.log(spread) + 40,
        xtol=1e-15,
        rtol=1e-15,
        maxiter=500,
    )
    return weights_at(R, float(np.exp(x)))


def weighted_cov(X: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Eq. 28 with Eq. 29's unbiased normaliser ``f = (sum m)^2 - sum m^2``, by explicit sum."""
    mu = m @ X
    S = np.zeros((X.shape[1], X.shape[1]))
    for k in range(X.shape[0]):
        d = X[k] - mu
        S += m[k] * np.outer(d, d)
    f = m.sum() ** 2 - np.sum(m**2)
    return S / f


def lowrank_prior(rng: np.random.Generator, D: int, M: int = 30):
    """A ProMP-like prior: mean and MLE covariance of ``M`` 'demo' weight vectors,
    plus the ProMP's relative diagonal regulariser (rank ``M - 1`` plus diagonal).

    Returns ``mean (D,), cov (D, D), demo_weights (M, D)``.
    """
    W = rng.standard_normal((M, D)) * np.linspace(0.1, 0.02, D) + rng.standard_normal(D)
    mu = W.mean(axis=0)
    S = (W - mu).T @ (W - mu) / M
    S[np.diag_indices_from(S)] += 1e-4 * np.mean(np.diag(S)) + 1e-12
    return mu, S, W
