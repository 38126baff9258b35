"""Tests of the CMA-ES baseline (pycma in the prior-whitened space)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from dereps.atomic import npz_bytes
from dereps.errors import CheckpointError, ConfigError, InvalidInputError, NonFiniteRewardError
from dereps.search.base import Optimizer
from dereps.search.cmaes import CMAES, CMAESConfig
from dereps.search.gaussian import Gaussian
from tests.search.test_base import QuadraticProblem, run, same_diagnostics

pytest.importorskip("cma")


@pytest.fixture(scope="module")
def big() -> QuadraticProblem:
    return QuadraticProblem(D=300)  # D >= 300: pycma uses TPA step-size adaptation


@pytest.fixture(scope="module")
def small() -> QuadraticProblem:
    return QuadraticProblem(D=30, k=5, rank=5)


def through_npz(state: dict) -> dict:
    """Save and load a state as an npz without pickle, as a checkpoint does."""
    with np.load(io.BytesIO(npz_bytes(state)), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_is_an_optimizer(small):
    assert isinstance(CMAES(small.prior), Optimizer)


def test_improves_the_quadratic_in_300d(big):
    # budget: 60 updates of K = 40; measured regret 0.7-2.8 % of the initial one on 4 seeds
    opt = run(CMAES(big.prior, CMAESConfig(n_rollouts=40)), big, updates=60)
    assert big.regret(opt.mean) < 0.01 * big.regret(big.prior.mean)
    assert opt.updates == 60 and len(opt.mean_rewards) == 61


def test_full_covariance_model_improves_too():
    P = QuadraticProblem(D=100)
    # budget: 40 updates of K = 20; measured 7-8.5 % of the initial regret on 3 seeds
    opt = run(CMAES(P.prior, CMAESConfig(n_rollouts=20, diagonal=False)), P, updates=40)
    assert P.regret(opt.mean) < 0.15 * P.regret(P.prior.mean)
    np.testing.assert_allclose(
        opt.distribution.chol @ opt.distribution.chol.T,
        opt.distribution.cov,
        rtol=1e-12,
        atol=1e-14,
    )


def test_starts_at_the_prior(small):
    opt = CMAES(small.prior)
    np.testing.assert_array_equal(opt.mean, small.prior.mean)
    np.testing.assert_allclose(opt.distribution.cov, small.prior.cov, rtol=1e-12, atol=1e-15)
    half = CMAES(small.prior, CMAESConfig(sigma0=0.5))
    np.testing.assert_allclose(
        half.distribution.cov, 0.25 * small.prior.cov, rtol=1e-12, atol=1e-15
    )


@pytest.mark.parametrize("diagonal", [True, False])
def test_samples_follow_the_reported_distribution(diagonal):
    K = 4000
    L = np.array([[1.0, 0, 0, 0], [0.5, 0.8, 0, 0], [0.2, -0.3, 0.6, 0], [0.0, 0.1, 0.2, 0.3]])
    prior = Gaussian(np.arange(4.0), L @ L.T)
    opt = CMAES(prior, CMAESConfig(n_rollouts=K, diagonal=diagonal))
    rng = np.random.default_rng(0)
    w = np.array([1.0, 0.2, 5.0, 1.0])
    for _ in range(3):  # make the covariance anisotropic (and correlated if full)
        W = opt.ask(rng)
        opt.tell(W, -np.sum(w * (W - 1.0) ** 2, axis=1) - 3 * (W[:, 0] - W[:, 2]) ** 2)
    dist = opt.distribution
    W = opt.ask(rng)
    z = np.linalg.solve(dist.chol, (W - dist.mean).T).T  # should be N(0, I)
    assert np.all(np.abs(z.mean(0)) < 5 / np.sqrt(K))
    assert np.all(np.abs(z.var(0) - 1) < 5 * np.sqrt(2 / K))
    off = np.corrcoef(z.T)[np.triu_indices(4, 1)]
    assert np.all(np.abs(off) < 5 / np.sqrt(K))
    assert not np.allclose(dist.cov, prior.cov, rtol=0.05)  # it did adapt


def test_same_seed_same_numbers(small):
    a, b = (run(CMAES(small.prior, CMAESConfig(n_rollouts=8)), small, 5, seed=7) for _ in range(2))
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.distribution.cov, b.distribution.cov)
    np.testing.assert_array_equal(a.ask(np.random.default_rng(0)), b.ask(np.random.default_rng(1)))
    c = run(CMAES(small.prior, CMAESConfig(n_rollouts=8)), small, 5, seed=8)
    assert not np.array_equal(a.mean, c.mean)


def test_rng_seeds_once_and_pending_ask_is_repeated(small):
    opt = CMAES(small.prior, CMAESConfig(n_rollouts=8))
    rng = np.random.default_rng(5)
    expected_seed = int(np.random.default_rng(5).integers(2**31 - 1))
    W1 = opt.ask(rng)
    after_first = rng.bit_generator.state
    np.testing.assert_array_equal(opt.ask(rng), W1)  # same pending population
    opt.tell(W1, small(W1))
    opt.ask(rng)
    assert rng.bit_generator.state == after_first  # later asks do not draw from rng
    assert int(opt.get_state()["seed"]) == expected_seed


@pytest.mark.parametrize("diagonal", [True, False])
@pytest.mark.parametrize("pending", [False, True])
def test_state_round_trip_is_bitwise(small, diagonal, pending):
    cfg = CMAESConfig(n_rollouts=8, diagonal=diagonal)
    opt = run(CMAES(small.prior, cfg), small, 6, seed=3)
    rng = np.random.default_rng(11)
    if pending:
        opt.ask(rng)
    st = through_npz(opt.get_state())
    clone = CMAES(small.prior, cfg)
    clone.set_state(st)
    assert clone.updates == 6 and clone.mean_rewards == opt.mean_rewards
    np.testing.assert_array_equal(clone.mean, opt.mean)
    np.testing.assert_array_equal(clone.distribution.cov, opt.distribution.cov)
    for _ in range(2):  # the next updates are bitwise the same
        Wa, Wb = opt.ask(rng), clone.ask(np.random.default_rng(0))
        np.testing.assert_array_equal(Wa, Wb)
        da, db = opt.tell(Wa, small(Wa)), clone.tell(Wb, small(Wb))
        np.testing.assert_array_equal(opt.mean, clone.mean)
        assert same_diagnostics(da, db)
    assert opt.step_size == clone.step_size


def test_state_before_any_ask(small):
    cfg = CMAESConfig(n_rollouts=8)
    opt = CMAES(small.prior, cfg)
    clone = CMAES(small.prior, cfg)
    clone.set_state(through_npz(opt.get_state()))
    np.testing.assert_array_equal(
        opt.ask(np.random.default_rng(2)), clone.ask(np.random.default_rng(2))
    )


def test_set_state_rejects_foreign_or_corrupt_states(small):
    opt = run(CMAES(small.prior, CMAESConfig(n_rollouts=8)), small, 3)
    st = opt.get_state()
    with pytest.raises(CheckpointError, match="config"):
        CMAES(small.prior, CMAESConfig(n_rollouts=10)).set_state(st)
    other = Gaussian(small.prior.mean + 1.0, small.prior.cov)
    with pytest.raises(CheckpointError, match="another prior"):
        CMAES(other, CMAESConfig(n_rollouts=8)).set_state(st)
    bad = dict(st, rewards=st["rewards"][:, ::-1].copy())  # another ranking, another state
    with pytest.raises(CheckpointError, match="did not reproduce"):
        CMAES(small.prior, CMAESConfig(n_rollouts=8)).set_state(bad)
    with pytest.raises(CheckpointError, match="lacks"):
        CMAES(small.prior, CMAESConfig(n_rollouts=8)).set_state({"seed": st["seed"]})


def test_non_finite_rewards_leave_the_state_unchanged(small):
    cfg = CMAESConfig(n_rollouts=8)
    opt, ref = (run(CMAES(small.prior, cfg), small, 2) for _ in range(2))
    rng = np.random.default_rng(4)
    W = opt.ask(rng)
    before = opt.get_state()
    R = small(W)
    for bad in (np.nan, np.inf, -np.inf):
        Rb = R.copy()
        Rb[3] = bad
        with pytest.raises(NonFiniteRewardError) as err:
            opt.tell(W, Rb)
        assert err.value.indices == (3,)
    after = opt.get_state()
    assert before.keys() == after.keys()
    for k in before:
        np.testing.assert_array_equal(before[k], after[k])
    assert opt.updates == 2
    # and the update then proceeds exactly as if nothing had happened
    Wr = ref.ask(np.random.default_rng(4))
    np.testing.assert_array_equal(W, Wr)
    opt.tell(W, R)
    ref.tell(Wr, R)
    np.testing.assert_array_equal(opt.mean, ref.mean)


def test_tell_and_ask_input_errors(small):
    opt = CMAES(small.prior, CMAESConfig(n_rollouts=8))
    rng = np.random.default_rng(0)
    with pytest.raises(InvalidInputError, match="without a pending ask"):
        opt.tell(np.zeros((8, 30)), np.zeros(8))
    with pytest.raises(InvalidInputError, match="population size K = 8"):
        opt.ask(rng, n=5)
    W = opt.ask(rng, n=8)
    with pytest.raises(InvalidInputError, match="latest ask"):
        opt.tell(W + 1e-12, small(W))
    with pytest.raises(InvalidInputError, match="shape"):
        opt.tell(W[:, :5], small(W))
    with pytest.raises(InvalidInputError, match="rewards must have shape"):
        opt.tell(W, small(W)[:4])
    opt.tell(W, small(W))  # still fine after the errors
    assert opt.updates == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_rollouts": 3}, "integer >= 4"),
        ({"n_rollouts": 10.5}, "integer >= 4"),
        ({"n_rollouts": True}, "integer >= 4"),
        ({"sigma0": 0.0}, "finite and > 0"),
        ({"sigma0": float("nan")}, "finite and > 0"),
        ({"sigma0": -1.0}, "finite and > 0"),
        ({"diagonal": 1}, "True or False"),
    ],
)
def test_bad_config_raises_with_the_valid_range(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        CMAESConfig(**kwargs)


def test_writes_nothing_and_prints_nothing(big, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    opt = run(CMAES(big.prior, CMAESConfig(n_rollouts=10)), big, 4)
    opt.set_state(opt.get_state())
    assert list(tmp_path.iterdir()) == []  # in particular no outcmaes/
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


@pytest.mark.parametrize("D", [30, 300])  # 300: TPA, which draws from np.random internally
def test_numpy_global_rng_is_left_untouched(D):
    P = QuadraticProblem(D=D, k=5, rank=5)
    outer = np.random.get_state()  # noqa: NPY002 - this test is about the legacy global RNG
    try:
        np.random.seed(1234)  # noqa: NPY002
        state = np.random.get_state()  # noqa: NPY002
        opt = run(CMAES(P.prior, CMAESConfig(n_rollouts=10)), P, 6)
        opt.set_state(opt.get_state())
        after = np.random.get_state()  # noqa: NPY002
        assert state[0] == after[0] and state[2:] == after[2:]
        np.testing.assert_array_equal(state[1], after[1])
    finally:
        np.random.set_state(outer)  # noqa: NPY002
