"""The Gaussian MLP policy of the DAPG baseline (mjrl's ``gaussian_mlp.MLP``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.baselines.dapg.mlp import MLP
from dereps.errors import InvalidInputError

__all__ = ["GaussianMLPPolicy"]


class GaussianMLPPolicy:
    """Gaussian policy with an MLP mean and a state-independent log-std (mjrl ``MLP``).

    Parameters
    ----------
    obs_dim, act_dim : int
    hidden : tuple of int
    rng : numpy.random.Generator
        Initial network weights.
    init_log_std, min_log_std, max_log_std : float

    The flat parameter vector ``theta`` is ``[network params, log_std]``.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...] = (32, 32),
        *,
        rng: np.random.Generator,
        init_log_std: float = 0.0,
        min_log_std: float = -3.0,
        max_log_std: float = 1.0,
    ) -> None:
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.net = MLP((self.obs_dim, *hidden, self.act_dim), "tanh", rng=rng, last_scale=0.01)
        self.min_log_std = float(min_log_std)
        self.max_log_std = float(max_log_std)
        self.log_std = np.clip(np.full(self.act_dim, float(init_log_std)),
                               self.min_log_std, self.max_log_std)
        self.in_shift = np.zeros(self.obs_dim)
        self.in_scale = np.ones(self.obs_dim)
        self.out_shift = np.zeros(self.act_dim)
        self.out_scale = np.ones(self.act_dim)

    # ------------------------------------------------------------------ parameters

    @property
    def n_params(self) -> int:
        return self.net.n_params + self.act_dim

    def get_flat(self) -> NDArray[np.float64]:
        return np.concatenate([self.net.params, self.log_std])

    def set_flat(self, theta: ArrayLike) -> None:
        th = np.asarray(theta, dtype=float)
        if th.shape != (self.n_params,):
            raise InvalidInputError(f"theta must have shape ({self.n_params},), got {th.shape}")
        self.net.set_params(th[: self.net.n_params])
        self.log_std = np.clip(th[self.net.n_params :], self.min_log_std, self.max_log_std)

    def set_transformations(self, in_shift: ArrayLike, in_scale: ArrayLike,
                            out_shift: ArrayLike, out_scale: ArrayLike) -> None:
        self.in_shift = np.asarray(in_shift, float).copy()
        self.in_scale = np.asarray(in_scale, float).copy()
        self.out_shift = np.asarray(out_shift, float).copy()
        self.out_scale = np.asarray(out_scale, float).copy()

    def get_state(self) -> dict[str, NDArray[np.float64]]:
        """The policy as numeric arrays (for checkpoints; no pickle)."""
        return {
            "params": self.net.params.copy(), "log_std": self.log_std.copy(),
            "in_shift": self.in_shift.copy(), "in_scale": self.in_scale.copy(),
            "out_shift": self.out_shift.copy(), "out_scale": self.out_scale.copy(),
        }

    def set_state(self, st: dict[str, NDArray[np.float64]]) -> None:
        self.net.set_params(st["params"])
        self.log_std = np.array(st["log_std"], dtype=float)
        self.set_transformations(st["in_shift"], st["in_scale"], st["out_shift"], st["out_scale"])

    # ------------------------------------------------------------------ distribution

    def _x(self, obs: ArrayLike) -> NDArray[np.float64]:
        return (np.asarray(obs, dtype=float) - self.in_shift) / (self.in_scale + 1e-8)

    def forward(self, obs: ArrayLike) -> tuple[Any, NDArray[np.float64]]:
        """Network cache and mean actions (B, act_dim) of observations (B, obs_dim)."""
        cache = self.net.forward(self._x(obs))
        return cache, cache.out * self.out_scale + self.out_shift

    def mean_action(self, obs: ArrayLike) -> NDArray[np.float64]:
        return self.forward(obs)[1]

    def sample(self, obs: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64]:
        """Actions ``mu(s) + sigma * eps``, ``eps ~ N(0, I)``."""
        mu = self.mean_action(obs)
        return mu + np.exp(self.log_std) * rng.standard_normal(mu.shape)

    def log_likelihood(self, obs: ArrayLike, act: ArrayLike) -> NDArray[np.float64]:
        mu = self.mean_action(obs)
        z = (np.asarray(act, float) - mu) / np.exp(self.log_std)
        return (-0.5 * np.sum(z * z, axis=1) - np.sum(self.log_std)
                - 0.5 * self.act_dim * np.log(2 * np.pi))

    def grad_log_likelihood(
        self, obs: ArrayLike, act: ArrayLike, weights: ArrayLike
    ) -> NDArray[np.float64]:
        """``sum_i w_i grad_theta log pi(a_i | s_i)``, flat (P,)."""
        cache, mu = self.forward(obs)
        w = np.asarray(weights, dtype=float)
        sig = np.exp(self.log_std)
        z = (np.asarray(act, float) - mu) / sig
        dmu = w[:, None] * z / sig  # d log pi / d mu = (a - mu) / sigma^2
        g_net = self.net.vjp(cache, dmu * self.out_scale)
        g_std = np.sum(w[:, None] * (z * z - 1.0), axis=0)
        return np.concatenate([g_net, g_std])

    def fisher_vector_product(self, cache: Any, v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Hessian of the mean KL (old = current) times ``v``: the Fisher matrix of the batch in ``cache``."""
        P = self.net.n_params
        B = cache.out.shape[0]
        Jv = self.net.jvp(cache, v[:P]) * self.out_scale  # d mu along v, (B, act_dim)
        u = Jv * np.exp(-2.0 * self.log_std)
        f_net = self.net.vjp(cache, u * self.out_scale) / B
        return np.concatenate([f_net, 2.0 * v[P:]])

    def mean_kl(self, obs: ArrayLike, other: GaussianMLPPolicy) -> float:
        """Mean over ``obs`` of ``KL(other || self)`` as mjrl computes it (``other`` = old)."""
        mu_n = self.mean_action(obs)
        mu_o = other.mean_action(obs)
        sn, so = np.exp(self.log_std), np.exp(other.log_std)
        num = (mu_o - mu_n) ** 2 + so**2 - sn**2
        den = 2.0 * sn**2 + 1e-8
        return float(np.mean(np.sum(num / den + self.log_std - other.log_std, axis=1)))

    def copy(self) -> GaussianMLPPolicy:
        new = object.__new__(GaussianMLPPolicy)
        new.__dict__.update(self.__dict__)
        new.net = object.__new__(MLP)
        new.net.__dict__.update(self.net.__dict__)
        new.net.params = self.net.params.copy()
        new.log_std = self.log_std.copy()
        return new
