"""Tests of the numpy MLP and Adam (dereps.baselines.dapg.mlp): exact derivatives, torch-like Adam."""

from __future__ import annotations

import numpy as np
import pytest

from dereps.baselines.dapg.mlp import MLP, Adam
from dereps.errors import ConfigError, InvalidInputError


def _net(activation: str, seed: int, sizes=(4, 6, 5, 3)) -> MLP:
    return MLP(sizes, activation, rng=np.random.default_rng(seed))


def _loss(net: MLP, params: np.ndarray, x: np.ndarray, dy: np.ndarray) -> float:
    return float(np.sum(net.forward(x, params).out * dy))


@pytest.mark.parametrize("activation", ["tanh", "relu"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vjp_matches_central_differences(activation: str, seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    net = _net(activation, seed)
    x = rng.standard_normal((7, 4))
    dy = rng.standard_normal((7, 3))
    g = net.vjp(net.forward(x), dy)
    eps = 1e-6
    fd = np.empty_like(g)
    for i in range(g.size):
        e = np.zeros_like(g)
        e[i] = eps
        fd[i] = (_loss(net, net.params + e, x, dy) - _loss(net, net.params - e, x, dy)) / (2 * eps)
    # relu kinks are measure-zero for Gaussian inputs; central differences are O(eps^2)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_jvp_matches_differences_and_is_the_adjoint_of_vjp(activation: str) -> None:
    rng = np.random.default_rng(7)
    net = _net(activation, 3)
    x = rng.standard_normal((5, 4))
    cache = net.forward(x)
    for _ in range(3):
        v = rng.standard_normal(net.n_params)
        jv = net.jvp(cache, v)
        eps = 1e-6
        fd = (net.forward(x, net.params + eps * v).out
              - net.forward(x, net.params - eps * v).out) / (2 * eps)
        np.testing.assert_allclose(jv, fd, rtol=1e-6, atol=1e-8)
        u = rng.standard_normal(jv.shape)
        # <u, J v> = <J^T u, v>
        assert abs(np.sum(u * jv) - net.vjp(cache, u) @ v) <= 1e-10 * (1 + abs(np.sum(u * jv)))


def test_input_vjp_matches_differences() -> None:
    rng = np.random.default_rng(11)
    net = _net("tanh", 4)
    x = rng.standard_normal((3, 4))
    dy = rng.standard_normal((3, 3))
    gx = net.input_vjp(net.forward(x), dy)
    eps = 1e-6
    fd = np.empty_like(x)
    for b in range(3):
        for i in range(4):
            e = np.zeros_like(x)
            e[b, i] = eps
            fd[b, i] = (np.sum(net(x + e) * dy) - np.sum(net(x - e) * dy)) / (2 * eps)
    np.testing.assert_allclose(gx, fd, rtol=1e-6, atol=1e-9)


def test_initialisation_is_seeded_and_scaled() -> None:
    a = MLP((3, 8, 2), rng=np.random.default_rng(5))
    b = MLP((3, 8, 2), rng=np.random.default_rng(5))
    c = MLP((3, 8, 2), rng=np.random.default_rng(5), last_scale=0.01)
    np.testing.assert_array_equal(a.params, b.params)
    # torch.nn.Linear bounds 1/sqrt(fan_in)
    assert np.all(np.abs(a.weight(0)) <= 1 / np.sqrt(3)) and np.all(np.abs(a.bias(1)) <= 1 / np.sqrt(8))
    np.testing.assert_array_equal(c.weight(0), a.weight(0))
    np.testing.assert_allclose(c.weight(1), 0.01 * a.weight(1), rtol=1e-15)
    np.testing.assert_allclose(c.bias(1), 0.01 * a.bias(1), rtol=1e-15)
    assert a.n_params == 3 * 8 + 8 + 8 * 2 + 2
    # the output is linear in the last layer's parameters
    x = np.random.default_rng(0).standard_normal((4, 3))
    h = np.tanh(x @ a.weight(0) + a.bias(0))
    np.testing.assert_allclose(a(x), h @ a.weight(1) + a.bias(1), rtol=1e-14)


def test_adam_first_steps_match_the_formula() -> None:
    opt = Adam(3, lr=0.1, betas=(0.9, 0.99), eps=1e-8)
    p = np.array([1.0, -2.0, 0.5])
    g1 = np.array([0.3, -4.0, 0.0])
    p1 = opt.step(p, g1)
    # bias-corrected first step: lr * g / (|g| + eps)
    np.testing.assert_allclose(p1, p - 0.1 * g1 / (np.abs(g1) + 1e-8), rtol=1e-12)
    g2 = np.array([-0.1, 1.0, 2.0])
    p2 = opt.step(p1, g2)
    m = 0.9 * 0.1 * g1 + 0.1 * g2
    v = 0.99 * 0.01 * g1**2 + 0.01 * g2**2
    m_hat, v_hat = m / (1 - 0.9**2), v / (1 - 0.99**2)
    np.testing.assert_allclose(p2, p1 - 0.1 * m_hat / (np.sqrt(v_hat) + 1e-8), rtol=1e-12)
    # weight decay adds wd * theta to the gradient (torch.optim.Adam)
    a, b = Adam(3, lr=0.1, weight_decay=0.5), Adam(3, lr=0.1)
    np.testing.assert_array_equal(a.step(p, g1), b.step(p, g1 + 0.5 * p))


def test_adam_state_round_trip_and_convergence() -> None:
    rng = np.random.default_rng(2)
    A = rng.standard_normal((6, 6))
    H = A @ A.T + np.eye(6)
    target = rng.standard_normal(6)
    opt = Adam(6, lr=0.05)
    p = np.zeros(6)
    for _ in range(50):
        p = opt.step(p, H @ (p - target))
    st = opt.get_state()
    twin = Adam(6, lr=0.05)
    twin.set_state(st)
    q = p.copy()
    for _ in range(2000):
        p = opt.step(p, H @ (p - target))
        q = twin.step(q, H @ (q - target))
    np.testing.assert_array_equal(p, q)
    np.testing.assert_allclose(p, target, atol=1e-3)


def test_validation() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError):
        MLP((3,), rng=rng)
    with pytest.raises(ConfigError):
        MLP((3, 0, 2), rng=rng)
    with pytest.raises(ConfigError):
        MLP((3, 2.5, 2), rng=rng)
    with pytest.raises(ConfigError):
        MLP((3, 2), "sigmoid", rng=rng)
    with pytest.raises(ConfigError):
        MLP((3, 2), rng=0)  # type: ignore[arg-type]
    net = MLP((3, 4, 2), rng=rng)
    with pytest.raises(InvalidInputError):
        net.forward(np.zeros((2, 4)))
    with pytest.raises(InvalidInputError):
        net.vjp(net.forward(np.zeros((2, 3))), np.zeros((2, 3)))
    with pytest.raises(InvalidInputError):
        net.jvp(net.forward(np.zeros((2, 3))), np.zeros(3))
    with pytest.raises(InvalidInputError):
        net.set_params(np.full(net.n_params, np.nan))
    for kw in ({"lr": 0.0}, {"betas": (1.0, 0.9)}, {"eps": 0.0}, {"weight_decay": -1.0}):
        with pytest.raises(ConfigError):
            Adam(3, **kw)
    with pytest.raises(ConfigError):
        Adam(0)
