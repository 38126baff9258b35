"""A small fully connected network in numpy, with hand-written derivatives.

:class:`MLP` computes ``y = f(x)`` for a batch ``x`` (B, n_in)::

    h_0 = x
    h_i = act(h_{i-1} W_i + b_i)        i = 1 .. L-1   (tanh or relu)
    y   = h_{L-1} W_L + b_L

with all parameters in one flat vector (layer by layer, each ``W_i`` of
shape (n_{i-1}, n_i) row-major, then ``b_i``), so an optimiser sees a single
array.  Three derivatives, all exact (``tests/baselines/dapg/test_mlp.py`` checks
them against central finite differences):

* :meth:`MLP.vjp` -- reverse mode, ``(dy (B, n_out)) -> d(sum dy . y)/dtheta``
  (the gradient of any loss whose gradient wrt ``y`` is ``dy``);
* :meth:`MLP.jvp` -- forward mode, ``(v (P,)) -> J v`` with ``J = dy/dtheta``
  (B, n_out), which the Fisher-vector products of natural gradients need;
* :meth:`MLP.input_vjp` -- ``dy -> dL/dx``.

Initialisation follows ``torch.nn.Linear``: weights and biases uniform in
``[-1/sqrt(n_in), 1/sqrt(n_in)]``; ``last_scale`` multiplies the last layer
(mjrl's Gaussian MLP policy uses 0.01).

:class:`Adam` is Kingma & Ba's optimiser with torch's conventions
(``weight_decay`` adds ``wd * theta`` to the gradient, bias-corrected moments,
``eps`` added to the root of the second moment).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.errors import ConfigError, InvalidInputError

__all__ = ["MLP", "Adam", "ForwardCache"]

ACTIVATIONS = ("tanh", "relu")


@dataclass(frozen=True)
class ForwardCache:
    """Intermediate values of a forward pass (inputs of each layer, pre-activations)."""

    inputs: tuple[NDArray[np.float64], ...]  # h_0 .. h_{L-1}
    pre: tuple[NDArray[np.float64], ...]  # z_1 .. z_{L-1} (hidden pre-activations)
    out: NDArray[np.float64]


class MLP:
    """A fully connected network with a flat parameter vector (see the module docstring).

    Parameters
    ----------
    sizes : sequence of int
        Layer widths ``(n_in, h_1, ..., n_out)``, at least two entries.
    activation : str
        ``"tanh"`` or ``"relu"`` for the hidden layers (the output is linear).
    rng : numpy.random.Generator
        Source of the initial parameters.
    last_scale : float
        Factor on the initial last-layer weights and bias.

    Attributes
    ----------
    sizes : tuple of int
    params : ndarray, shape (P,)
        The flat parameter vector (weights and biases of every layer).
    """

    def __init__(
        self,
        sizes: Sequence[int],
        activation: str = "tanh",
        *,
        rng: np.random.Generator,
        last_scale: float = 1.0,
    ) -> None:
        if isinstance(sizes, str) or not all(
            isinstance(s, int | np.integer) and not isinstance(s, bool) for s in sizes
        ):
            raise ConfigError(f"sizes must be a sequence of integer widths, got {sizes!r}")
        sizes = tuple(int(s) for s in sizes)
        if len(sizes) < 2 or any(s < 1 for s in sizes):
            raise ConfigError(f"sizes must be >= 2 positive widths, got {sizes}")
        if activation not in ACTIVATIONS:
            raise ConfigError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
        if not isinstance(rng, np.random.Generator):
            raise ConfigError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if not np.isfinite(last_scale):
            raise ConfigError(f"last_scale must be finite, got {last_scale!r}")
        self.sizes = sizes
        self.activation = activation
        self._shapes: list[tuple[slice, tuple[int, int], slice]] = []
        i = 0
        for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
            w = slice(i, i + n_in * n_out)
            i += n_in * n_out
            b = slice(i, i + n_out)
            i += n_out
            self._shapes.append((w, (n_in, n_out), b))
        self.params = np.empty(i)
        for k, (w, shape, b) in enumerate(self._shapes):
            bound = 1.0 / np.sqrt(shape[0])
            scale = last_scale if k == len(self._shapes) - 1 else 1.0
            self.params[w] = scale * rng.uniform(-bound, bound, shape[0] * shape[1])
            self.params[b] = scale * rng.uniform(-bound, bound, shape[1])

    # ------------------------------------------------------------------ parameters

    @property
    def n_params(self) -> int:
        return int(self.params.size)

    @property
    def n_layers(self) -> int:
        return len(self._shapes)

    def weight(self, k: int, params: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """View of layer ``k``'s weight matrix (n_in, n_out) in ``params`` (default: own)."""
        p = self.params if params is None else params
        w, shape, _ = self._shapes[k]
        return p[w].reshape(shape)

    def bias(self, k: int, params: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """View of layer ``k``'s bias (n_out,) in ``params`` (default: own)."""
        p = self.params if params is None else params
        return p[self._shapes[k][2]]

    def set_params(self, params: ArrayLike) -> None:
        p = np.asarray(params, dtype=float)
        if p.shape != self.params.shape or not np.all(np.isfinite(p)):
            raise InvalidInputError(
                f"params must be a finite vector of shape {self.params.shape}, got {p.shape}"
            )
        self.params = p.copy()

    # ------------------------------------------------------------------ passes

    def _act(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.tanh(z) if self.activation == "tanh" else np.maximum(z, 0.0)

    def _dact(self, z: NDArray[np.float64], h: NDArray[np.float64]) -> NDArray[np.float64]:
        """Derivative of the activation at ``z`` (``h = act(z)``)."""
        return 1.0 - h * h if self.activation == "tanh" else (z > 0.0).astype(float)

    def forward(self, x: ArrayLike, params: NDArray[np.float64] | None = None) -> ForwardCache:
        """Forward pass of a batch ``x`` (B, n_in); the output is ``cache.out`` (B, n_out)."""
        h = np.asarray(x, dtype=float)
        if h.ndim != 2 or h.shape[1] != self.sizes[0]:
            raise InvalidInputError(f"x must have shape (B, {self.sizes[0]}), got {h.shape}")
        inputs, pre = [h], []
        L = self.n_layers
        for k in range(L):
            z = h @ self.weight(k, params) + self.bias(k, params)
            if k < L - 1:
                pre.append(z)
                h = self._act(z)
                inputs.append(h)
            else:
                h = z
        return ForwardCache(tuple(inputs), tuple(pre), h)

    def __call__(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.forward(x).out

    def vjp(self, cache: ForwardCache, dy: ArrayLike) -> NDArray[np.float64]:
        """``sum_b dy_b . dy_b/dtheta`` as a flat vector (P,) (reverse mode)."""
        g, _ = self._backward(cache, np.asarray(dy, dtype=float), need_input=False)
        return g

    def input_vjp(self, cache: ForwardCache, dy: ArrayLike) -> NDArray[np.float64]:
        """``dy . dy/dx`` per sample, shape (B, n_in)."""
        return self._backward(cache, np.asarray(dy, dtype=float), need_input=True)[1]

    def _backward(
        self, cache: ForwardCache, dy: NDArray[np.float64], need_input: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Parameter gradient (P,) and, if ``need_input``, the input gradient (B, n_in).

        Without ``need_input`` the second array is the gradient with respect
        to the first hidden layer's output (a by-product, not the input's).
        """
        if dy.shape != cache.out.shape:
            raise InvalidInputError(f"dy must have shape {cache.out.shape}, got {dy.shape}")
        grad = np.empty_like(self.params)
        L = self.n_layers
        d = dy
        for k in range(L - 1, -1, -1):
            w, shape, b = self._shapes[k]
            h_in = cache.inputs[k]
            grad[w] = (h_in.T @ d).reshape(-1)
            grad[b] = d.sum(axis=0)
            if k > 0 or need_input:
                d = d @ self.weight(k).T
                if k > 0:
                    d = d * self._dact(cache.pre[k - 1], cache.inputs[k])
        return grad, d

    def jvp(self, cache: ForwardCache, v: ArrayLike) -> NDArray[np.float64]:
        """``J v`` (B, n_out) for a parameter direction ``v`` (P,) (forward mode)."""
        v = np.asarray(v, dtype=float)
        if v.shape != self.params.shape:
            raise InvalidInputError(f"v must have shape {self.params.shape}, got {v.shape}")
        L = self.n_layers
        dz = cache.inputs[0] @ self.weight(0, v) + self.bias(0, v)  # x has no tangent
        for k in range(1, L):
            dh = dz * self._dact(cache.pre[k - 1], cache.inputs[k])
            dz = cache.inputs[k] @ self.weight(k, v) + self.bias(k, v) + dh @ self.weight(k)
        return dz


class Adam:
    """Adam (Kingma & Ba 2015) on a flat parameter vector, with torch's conventions.

    Parameters
    ----------
    n : int
        Number of parameters.
    lr : float
    betas : (float, float)
    eps : float
    weight_decay : float
        L2 coefficient added to the gradient (``torch.optim.Adam``'s ``weight_decay``).
    """

    def __init__(
        self,
        n: int,
        lr: float = 1e-3,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
    ) -> None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ConfigError(f"n must be an integer >= 1, got {n!r}")
        try:
            lr, eps, weight_decay = float(lr), float(eps), float(weight_decay)
            b1, b2 = (float(b) for b in betas)
        except (TypeError, ValueError):
            raise ConfigError("lr, betas, eps and weight_decay must be numbers") from None
        if not (np.isfinite(lr) and lr > 0):
            raise ConfigError(f"lr must be > 0, got {lr!r}")
        if not (0.0 <= b1 < 1.0 and 0.0 <= b2 < 1.0):
            raise ConfigError(f"betas must be in [0, 1), got {betas!r}")
        if not (eps > 0 and weight_decay >= 0):
            raise ConfigError(f"eps must be > 0 and weight_decay >= 0, got {eps!r}, {weight_decay!r}")
        self.lr = lr
        self.b1, self.b2 = b1, b2
        self.eps = eps
        self.weight_decay = weight_decay
        self.m = np.zeros(n)
        self.v = np.zeros(n)
        self.t = 0

    def step(self, params: NDArray[np.float64], grad: NDArray[np.float64]) -> NDArray[np.float64]:
        """The parameters after one step on ``grad`` (of a loss to minimise)."""
        g = grad + self.weight_decay * params if self.weight_decay else grad
        self.t += 1
        self.m = self.b1 * self.m + (1.0 - self.b1) * g
        self.v = self.b2 * self.v + (1.0 - self.b2) * g * g
        m_hat = self.m / (1.0 - self.b1**self.t)
        v_hat = self.v / (1.0 - self.b2**self.t)
        return params - self.lr * m_hat / (np.sqrt(v_hat) + self.eps)

    def get_state(self) -> dict[str, NDArray[np.float64]]:
        return {"m": self.m.copy(), "v": self.v.copy(), "t": np.array(self.t)}

    def set_state(self, st: dict[str, NDArray[np.float64]]) -> None:
        self.m = np.array(st["m"], dtype=float)
        self.v = np.array(st["v"], dtype=float)
        self.t = int(st["t"])
