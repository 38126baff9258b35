"""CMA-ES baseline (pycma) over ProMP weights, whitened by the prior.

pycma has no option for a full initial covariance, so the search runs in
the space whitened by the prior (the demonstrations' ProMP)::

    theta = mu_0 + L z,        L = prior.chol,  z ~ CMA-ES(x0 = 0, sigma0)

With ``sigma0 = 1`` the first population is drawn from the prior itself,
like REPS's first update; the population size is ``K`` (``n_rollouts``), the
same number of rollouts per update as REPS.  pycma minimises, so it is told
``-rewards``.

Covariance model (``diagonal``)
-------------------------------
Default ``diagonal=True``: pycma's ``CMA_diagonal=True`` (sep-CMA-ES, Ros and
Hansen 2008) learns a diagonal covariance *in the whitened space* (the
prior's correlations are kept through ``L``), in linear time and memory.
The full model's ask runs pycma's O(D^3) eigendecomposition every one or
two updates at the dimensions of the built-in tasks (its lazy-update gap is
about one generation there).  Its learning rates are also tiny in these
dimensions (``c_mu ~ 2 mu_eff / D^2``, about 3e-4 at D = 420, K = 100), so
in a few hundred updates it barely moves off the identity, whereas the
separable rates are about ``(D + 1.5) / 3`` times larger.
``diagonal=False`` is kept for comparison.  Timings and a comparison of
the two models: ``benchmarks/bench_core.py`` and ``docs/results/optimisers.md``.

Step-size adaptation is pycma's default: CSA for D < 300, two-point
adaptation (TPA, whose first two samples of every population are a mirrored
pair along the last mean shift) for D >= 300.

Randomness (house rule: every draw comes from the Generator passed in)
-----------------------------------------------------------------------
* pycma's ``seed`` option *reseeds numpy's global RNG* (``np.random.seed``)
  and, without a seed, seeds it from the clock.  It is never used here:
  ``seed`` is NaN and pycma's ``randn`` option is a private
  ``numpy.random.Generator`` (PCG64) that is seeded once, on the first
  :meth:`CMAES.ask`, with ``rng.integers(2**31 - 1)``.  Every sample pycma
  draws comes from that Generator, so the same seed gives the same numbers;
  the ``rng`` passed to later asks is not used.
* pycma 4.x still draws from the *global* RNG in TPA's consistency check
  (``CMAAdaptSigmaTPA.check_consistency``: ``np.random.randint`` picks which
  coordinates to check for a warning; it does not affect any number).  Every
  pycma call is therefore wrapped in a save/restore of ``np.random``'s
  state: the global RNG is left exactly as it was.
* Options ``verbose=-9, verb_log=0, verb_disp=0``: nothing is printed and
  no ``outcmaes/`` folder is written.

Checkpoints: replay, not pickle
-------------------------------
pycma's state (mean, step size, diagonal scaling or covariance and its
eigensystem, evolution paths, TPA state, counters, fitness history, ...)
lives in many nested objects whose layout changes between versions;
serialising it would mean pickling, which this project does not allow in
files.  Since pycma is deterministic given its random numbers and the
values it is told, :meth:`CMAES.get_state` stores only the seed of the
private Generator and the rewards of every update (``updates x K``
floats).  :meth:`CMAES.set_state` builds a fresh pycma instance and replays
every ask/tell, which reproduces its state bitwise (verified against the
stored mean, step size and coordinate-wise standard deviations; a mismatch,
e.g. another pycma version or BLAS, raises
:class:`~dereps.errors.CheckpointError`).  Replay costs one pycma ask + tell
per recorded update, i.e. about the optimiser's own time of the run so far
(not the rollouts'); ``benchmarks/bench_core.py`` times it.

Interface deviations from REPS
------------------------------
* :meth:`CMAES.ask` returns exactly ``K`` samples (``n`` must be None or K);
  calling it again before :meth:`CMAES.tell` returns the same pending
  samples (pycma allows one outstanding population).
* :meth:`CMAES.tell` accepts only the samples of the pending ask (bitwise),
  because pycma's update uses their internal representation.
* :meth:`CMAES.tell_mean` only records the reward (no revisiting).
* Diagnostics: ``eta`` and ``kl`` are NaN, ``ess`` is pycma's ``mu_eff``
  of the recombination weights, ``alpha = 1``, ``expanded = False``,
  ``buffer_size = 0``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.errors import CheckpointError, ConfigError, InvalidInputError
from dereps.search.base import NoRevisiting, UpdateDiagnostics, validate_batch
from dereps.search.gaussian import Gaussian, robust_cholesky

__all__ = ["CMAESConfig", "CMAES"]

MIN_ROLLOUTS = 4  # TPA (D >= 300) needs a mirrored pair plus at least one more sample


@dataclass(frozen=True)
class CMAESConfig:
    """Configuration of :class:`CMAES`.

    Parameters
    ----------
    n_rollouts : int
        Population size ``K`` (same rollouts per update as REPS; paper: 100),
        integer >= 4.
    sigma0 : float
        Initial step size in units of the prior's standard deviations
        (the whitened space); 1 samples the first population from the
        prior.  Finite, > 0.
    diagonal : bool
        True (default): separable CMA-ES (``CMA_diagonal=True``), a diagonal
        covariance in the whitened space, linear cost in D.  False: full
        covariance, O(D^2) per update plus a lazy O(D^3) eigendecomposition.
    exact_min_eig : bool
        Diagnostics: smallest covariance eigenvalue by LAPACK, or by default
        by inverse iteration (an upper bound), as in :class:`REPSConfig`.
    """

    n_rollouts: int = 100
    sigma0: float = 1.0
    diagonal: bool = True
    exact_min_eig: bool = False

    def __post_init__(self) -> None:
        K = self.n_rollouts
        if isinstance(K, bool) or int(K) != K or K < MIN_ROLLOUTS:
            raise ConfigError(
                f"n_rollouts (K, the population size) must be an integer >= {MIN_ROLLOUTS}, got {K}"
            )
        if not (np.isfinite(self.sigma0) and self.sigma0 > 0):
            raise ConfigError(
                f"sigma0 must be finite and > 0 (prior standard deviations), got {self.sigma0}"
            )
        if not isinstance(self.diagonal, bool):
            raise ConfigError(f"diagonal must be True or False, got {self.diagonal!r}")


@contextlib.contextmanager
def _global_rng_preserved() -> Iterator[None]:
    """Restore numpy's global RNG state after the block (pycma touches it)."""
    state = np.random.get_state()  # noqa: NPY002 - the legacy global RNG is what pycma uses
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def _import_cma() -> Any:
    try:
        import cma
    except ImportError:  # pragma: no cover - depends on the environment
        raise ConfigError(
            "the CMA-ES baseline needs pycma: pip install 'dereps[baselines]' (cma>=3.3)"
        ) from None
    return cma


class CMAES(NoRevisiting):
    """CMA-ES (pycma) in the prior-whitened weight space, as an ask/tell optimiser.

    Parameters
    ----------
    prior : Gaussian
        The ProMP's ``N(mu_0, Sigma_0)``: the search starts at ``mu_0`` and
        runs in the space whitened by ``Sigma_0``'s Cholesky factor.
    config : CMAESConfig, optional

    Notes
    -----
    See the module docstring for randomness, checkpoints and the deviations
    from :class:`~dereps.search.reps.REPS`'s interface.
    """

    def __init__(self, prior: Gaussian, config: CMAESConfig | None = None) -> None:
        self.config = config or CMAESConfig()
        self._cma = _import_cma()
        self._prior = prior
        self._mu0 = np.array(prior.mean, dtype=float)
        self._L = np.array(prior.chol, dtype=float)
        self.last_diagnostics: UpdateDiagnostics | None = None
        self._reset(seed=None)

    # ------------------------------------------------------------ internals
    def _reset(self, seed: int | None) -> None:
        self._seed = seed
        self._gen = None if seed is None else np.random.default_rng(seed)
        self._rewards: list[NDArray[np.float64]] = []
        self._mean_rewards: list[float] = []
        self._pending_z: list[NDArray[np.float64]] | None = None
        self._pending_theta: NDArray[np.float64] | None = None
        self._dist: Gaussian | None = None
        self._mean: NDArray[np.float64] | None = None
        opts = {
            "seed": float("nan"),  # never let pycma seed numpy's global RNG
            "randn": self._randn,
            "popsize": int(self.config.n_rollouts),
            "CMA_diagonal": bool(self.config.diagonal),
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
            "verb_time": False,
        }
        with _global_rng_preserved():
            self._es = self._cma.CMAEvolutionStrategy(
                np.zeros(self.dim), float(self.config.sigma0), opts
            )

    def _randn(self, *shape: int) -> NDArray[np.float64]:
        """pycma's ``randn(lam, N)``: standard normals from the private Generator."""
        if self._gen is None:
            raise RuntimeError("pycma drew a random number outside CMAES.ask")  # invariant
        return self._gen.standard_normal(shape)

    def _ask_z(self) -> list[NDArray[np.float64]]:
        with _global_rng_preserved():
            return self._es.ask()

    def _tell_z(self, Z: list[NDArray[np.float64]], rewards: NDArray[np.float64]) -> None:
        with _global_rng_preserved():
            self._es.tell(Z, [-float(r) for r in rewards])  # pycma minimises

    def _z_std(self) -> NDArray[np.float64]:
        es = self._es
        return es.sigma * es.sigma_vec.scaling * np.sqrt(es.sm.variances)

    # ------------------------------------------------------------ accessors
    @property
    def dim(self) -> int:
        return int(self._mu0.size)

    @property
    def updates(self) -> int:
        return len(self._rewards)

    @property
    def mean(self) -> NDArray[np.float64]:
        """``mu_0 + L m`` with ``m`` pycma's mean in the whitened space, shape ``(D,)``."""
        if self._mean is None:
            m = self._mu0 + self._L @ np.asarray(self._es.mean, dtype=float)
            m.setflags(write=False)
            self._mean = m
        return self._mean

    @property
    def step_size(self) -> float:
        """pycma's ``sigma`` (whitened units)."""
        return float(self._es.sigma)

    @property
    def mean_rewards(self) -> tuple[float, ...]:
        """Rewards of the mean reported by :meth:`tell_mean`."""
        return tuple(self._mean_rewards)

    @property
    def distribution(self) -> Gaussian:
        """``N(mean, L C_z L^T)``, ``C_z`` pycma's covariance of ``z`` (sigma^2 included).

        Diagonal model: ``C_z = diag(s^2)`` and the factor is ``L diag(s)``.
        Full model: ``C_z = sigma^2 S C S`` (``S`` pycma's diagonal decoding,
        ``C`` its covariance matrix; the eigensystem pycma samples from may
        lag ``C`` by its lazy-update gap) and the factor is ``L chol(C_z)``.
        Computed once per update (O(D^3)), right after :meth:`tell` (a
        later ask may update pycma's eigensystem, and round ``C`` anew).
        """
        if self._dist is None:
            if self.config.diagonal:
                chol = self._L * self._z_std()[None, :]
            else:
                es = self._es
                sv = es.sigma_vec.scaling * np.ones(self.dim)
                Cz = es.sigma**2 * (sv[:, None] * np.asarray(es.sm.C) * sv[None, :])
                Lz, _ = robust_cholesky(0.5 * (Cz + Cz.T))
                chol = self._L @ Lz
            self._dist = Gaussian.from_factor(self.mean, chol @ chol.T, chol)
        return self._dist

    # -------------------------------------------------------------- ask/tell
    def ask(self, rng: np.random.Generator, n: int | None = None) -> NDArray[np.float64]:
        """The ``K`` samples of the next population, shape ``(K, D)``.

        The first call seeds the private Generator with
        ``rng.integers(2**31 - 1)``; later calls do not use ``rng``.  Calling
        ``ask`` again before :meth:`tell` returns the same samples.

        Raises
        ------
        InvalidInputError
            If ``n`` is neither None nor ``K``.
        """
        K = int(self.config.n_rollouts)
        if n is not None and int(n) != K:
            raise InvalidInputError(
                f"CMA-ES samples exactly its population size K = {K}, got n = {n}"
            )
        if self._pending_theta is None:
            if self._gen is None:
                self._seed = int(rng.integers(2**31 - 1))
                self._gen = np.random.default_rng(self._seed)
            Z = self._ask_z()
            theta = self._mu0 + np.asarray(Z) @ self._L.T
            theta.setflags(write=False)
            self._pending_z, self._pending_theta = Z, theta
        return self._pending_theta.copy()

    def tell(self, samples: ArrayLike, rewards: ArrayLike) -> UpdateDiagnostics:
        """One CMA-ES generation from the pending population and its rewards.

        Parameters
        ----------
        samples : array_like, shape (K, D)
            Exactly the samples returned by the latest :meth:`ask`.
        rewards : array_like, shape (K,)
            Finite rewards (higher is better).

        Raises
        ------
        NonFiniteRewardError
            If a reward is NaN or inf; nothing changes.
        InvalidInputError
            On wrong shapes, without a pending ask, or if ``samples`` are
            not the pending ones; nothing changes.
        """
        X, R = validate_batch(samples, rewards, self.dim, min_k=MIN_ROLLOUTS)
        if self._pending_theta is None or self._pending_z is None:
            raise InvalidInputError("CMAES.tell without a pending ask")
        if not np.array_equal(X, self._pending_theta):
            raise InvalidInputError(
                "CMAES.tell accepts only the samples of the latest ask (pycma updates "
                "from its own representation of them)"
            )
        R = R.copy()
        self._tell_z(self._pending_z, R)
        self._rewards.append(R)
        self._pending_z = self._pending_theta = None
        self._dist = None
        self._mean = None
        new = self.distribution
        diag = UpdateDiagnostics.of_samples(
            self.updates,
            R,
            entropy=new.entropy(),
            min_eig=new.min_eigenvalue(exact=self.config.exact_min_eig),
            ess=float(self._es.sp.weights.mueff),
        )
        self.last_diagnostics = diag
        return diag

    # ------------------------------------------------------------ checkpoint
    def _fingerprint(self) -> NDArray[np.float64]:
        c = self.config
        return np.array([self.dim, c.n_rollouts, c.sigma0, float(c.diagonal)], dtype=float)

    def get_state(self) -> dict[str, NDArray[np.float64]]:
        """The seed, every update's rewards and a bitwise check of pycma's state (no pickle).

        Keys: ``seed`` (-1 before the first ask), ``rewards`` ``(updates, K)``,
        ``pending`` (an ask is outstanding), ``mean_rewards``, ``config``,
        ``prior_mean``, ``prior_chol_diag``, ``cma_version`` (a unicode
        array), ``check_mean``/``check_sigma``/``check_std`` (pycma's
        whitened mean, step size and coordinate-wise standard deviations,
        compared bitwise after the replay).
        """
        K = int(self.config.n_rollouts)
        return {
            "seed": np.array(-1 if self._seed is None else self._seed, dtype=np.int64),
            "rewards": (
                np.array(self._rewards, dtype=float) if self._rewards else np.zeros((0, K))
            ),
            "pending": np.array(self._pending_theta is not None),
            "mean_rewards": np.array(self._mean_rewards, dtype=float),
            "config": self._fingerprint(),
            "prior_mean": self._mu0.copy(),
            "prior_chol_diag": np.diag(self._L).copy(),
            "cma_version": np.array(str(self._cma.__version__)),
            "check_mean": np.array(self._es.mean, dtype=float),
            "check_sigma": np.array(float(self._es.sigma)),
            "check_std": self._z_std(),
        }

    def set_state(self, st: dict[str, NDArray[np.float64]]) -> None:
        """Rebuild pycma's state by replaying the recorded updates (bitwise).

        Raises
        ------
        CheckpointError
            If the state belongs to another configuration or prior, or the
            replay does not reproduce the recorded pycma state (another pycma
            version, BLAS or platform).
        """
        try:
            version = str(np.asarray(st["cma_version"]))
            if not np.array_equal(np.asarray(st["config"], dtype=float), self._fingerprint()):
                raise CheckpointError(
                    f"CMA-ES state is for config [D, K, sigma0, diagonal] = "
                    f"{np.asarray(st['config']).tolist()}, this optimiser has "
                    f"{self._fingerprint().tolist()}"
                )
            if not (
                np.array_equal(st["prior_mean"], self._mu0)
                and np.array_equal(st["prior_chol_diag"], np.diag(self._L))
            ):
                raise CheckpointError("CMA-ES state was recorded with another prior")
            seed = int(st["seed"])
            rewards = np.asarray(st["rewards"], dtype=float).reshape(-1, self.config.n_rollouts)
            pending = bool(st["pending"])
            mean_rewards = [float(x) for x in np.atleast_1d(st["mean_rewards"])]
            check_mean = np.asarray(st["check_mean"], dtype=float)
            check_sigma = float(st["check_sigma"])
            check_std = np.asarray(st["check_std"], dtype=float)
        except KeyError as e:
            raise CheckpointError(f"CMA-ES state lacks {e}") from None
        self._reset(seed=None if seed < 0 else seed)
        if rewards.shape[0] or pending:
            if self._gen is None:
                raise CheckpointError("CMA-ES state has updates but no seed")
        for R in rewards:
            self._tell_z(self._ask_z(), R)
            self._rewards.append(R.copy())
        if rewards.shape[0]:
            _ = self.distribution  # as tell does: before a pending ask touches pycma's state
        if pending:
            Z = self._ask_z()
            theta = self._mu0 + np.asarray(Z) @ self._L.T
            theta.setflags(write=False)
            self._pending_z, self._pending_theta = Z, theta
        self._mean_rewards = mean_rewards
        if not (
            np.array_equal(np.asarray(self._es.mean, dtype=float), check_mean)
            and float(self._es.sigma) == check_sigma
            and np.array_equal(self._z_std(), check_std)
        ):
            raise CheckpointError(
                f"replaying {rewards.shape[0]} CMA-ES updates did not reproduce the recorded "
                f"state (recorded with pycma {version}, running {self._cma.__version__})"
            )
