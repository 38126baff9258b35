"""The value baselines of the DAPG baseline (mjrl's ``MLPBaseline`` and ``LinearBaseline``).

A value baseline regresses the discounted returns of the sampled episodes
on state and time features; DAPG's advantages subtract its prediction.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dereps.baselines.dapg.config import DAPGConfig
from dereps.baselines.dapg.mlp import MLP, Adam

__all__ = ["MLPBaseline", "LinearBaseline"]


def _time_features(N: int, T: int) -> NDArray[np.float64]:
    al = np.tile(np.arange(T) / 1000.0, N)[:, None]
    return al


class MLPBaseline:
    """mjrl's ``MLPBaseline``: a (128, 128) ReLU network regressing discounted returns."""

    def __init__(self, obs_dim: int, config: DAPGConfig, rng: np.random.Generator) -> None:
        self.net = MLP((obs_dim + 4, *config.vf_hidden, 1), "relu", rng=rng)
        self.opt = Adam(self.net.n_params, lr=config.vf_lr, weight_decay=config.vf_reg)
        self.batch = config.vf_batch
        self.epochs = config.vf_epochs

    def _features(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        N, T, d = obs.shape
        o = np.clip(obs.reshape(N * T, d), -10, 10) / 10.0
        al = _time_features(N, T)
        return np.concatenate([o, al, al**2, al**3, al**4], axis=1)

    def predict(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        N, T, _ = obs.shape
        return self.net(self._features(obs))[:, 0].reshape(N, T)

    def fit(self, obs: NDArray[np.float64], returns: NDArray[np.float64],
            rng: np.random.Generator) -> tuple[float, float]:
        """Fit to ``returns`` (N, T); returns the relative squared error before and after."""
        X = self._features(obs)
        y = returns.reshape(-1)
        n = y.size
        denom = float(np.sum(y**2)) + 1e-8
        err_before = float(np.sum((y - self.net(X)[:, 0]) ** 2)) / denom
        for _ in range(self.epochs):
            idx = rng.permutation(n)
            for mb in range(n // self.batch - 1):
                sel = idx[mb * self.batch : (mb + 1) * self.batch]
                cache = self.net.forward(X[sel])
                d = 2.0 * (cache.out[:, 0] - y[sel]) / sel.size  # MSE gradient
                g = self.net.vjp(cache, d[:, None])
                self.net.params = self.opt.step(self.net.params, g)
        err_after = float(np.sum((y - self.net(X)[:, 0]) ** 2)) / denom
        return err_before, err_after

    def get_state(self) -> dict[str, NDArray[np.float64]]:
        return {"params": self.net.params.copy(),
                **{f"adam_{k}": v for k, v in self.opt.get_state().items()}}

    def set_state(self, st: dict[str, NDArray[np.float64]]) -> None:
        self.net.set_params(st["params"])
        self.opt.set_state({k[5:]: v for k, v in st.items() if k.startswith("adam_")})


class LinearBaseline:
    """mjrl's ``LinearBaseline``: ridge regression on ``[clip(s), t, t^2, t^3, 1]``."""

    def __init__(self, obs_dim: int, reg: float = 1e-5) -> None:
        self.coeffs = np.zeros(obs_dim + 4)
        self.reg = reg

    def _features(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        N, T, d = obs.shape
        o = np.clip(obs.reshape(N * T, d), -10, 10)
        al = _time_features(N, T)
        return np.concatenate([o, al, al**2, al**3, np.ones_like(al)], axis=1)

    def predict(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        N, T, _ = obs.shape
        return (self._features(obs) @ self.coeffs).reshape(N, T)

    def fit(self, obs: NDArray[np.float64], returns: NDArray[np.float64],
            rng: np.random.Generator) -> tuple[float, float]:
        X = self._features(obs)
        y = returns.reshape(-1)
        denom = float(np.sum(y**2)) + 1e-8
        before = float(np.sum((y - X @ self.coeffs) ** 2)) / denom
        reg = self.reg
        for _ in range(10):
            c = np.linalg.lstsq(X.T @ X + reg * np.eye(X.shape[1]), X.T @ y, rcond=None)[0]
            if np.all(np.isfinite(c)):
                break
            reg *= 10
        self.coeffs = np.asarray(c, dtype=float)
        return before, float(np.sum((y - X @ c) ** 2)) / denom

    def get_state(self) -> dict[str, NDArray[np.float64]]:
        return {"coeffs": self.coeffs.copy()}

    def set_state(self, st: dict[str, NDArray[np.float64]]) -> None:
        self.coeffs = np.array(st["coeffs"], dtype=float)
