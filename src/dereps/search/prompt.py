"""PROMPT baseline: ProMP + stochastic-gradient search -- a RE-IMPLEMENTATION.

PROMPT (T. Löw, T. Bandyopadhyay, J. Williams, P. V. K. Borges, "PROMPT:
Probabilistic Motion Primitives based Trajectory Planning", RSS 2021) has no
public code, and its text could not be consulted while writing this module.
What could be verified, and from where:

* The implemented paper (section 4.3) describes PROMPT as "a combination of
  ProMP and Stochastic Gradient method.  It generates the noisy
  trajectories using the learned distribution from ProMP, and then
  calculates stochastic gradients to determine the direction of
  optimization for the next learning step."  Its Fig. 8 reports that
  PROMPT improves about as fast as the proposed method at first, then
  stalls in a local optimum below the threshold.
* A secondary source (third-party lecture notes citing the RSS paper,
  roboticsproceedings.org/rss17/p058; not the paper itself) summarises
  PROMPT as a mobile-robot planner whose trajectories are ``tau = Phi w``
  with ``w ~ N(mu, Sigma)``, the ProMP being fitted to trajectories
  generated with the vehicle's kinematics, and planning done by sampling
  weights from it.  Nothing there describes the gradient step.

PROMPT is therefore re-cast here, as the implemented paper uses it, as an
episodic optimiser of the task reward over the ProMP weights.  Everything
below beyond "sample noisy weight vectors from the ProMP distribution,
estimate a stochastic gradient from their rewards, step the mean" is this
package's choice, i.e. a GUESS, and is labelled as such.

What is implemented
-------------------
Search in the space whitened by the prior (the demonstrations' ProMP,
``Sigma_0 = L L^T``): the policy is ``mu = mu_0 + L m`` and update ``t``
samples (the "noisy trajectories from the learned ProMP distribution" of
the description)::

    theta_k = mu + sigma_t L eps_k,   eps_k ~ N(0, I),   k = 1..K

i.e. from the ProMP's own distribution ``N(mu, sigma_t^2 Sigma_0)`` moved to
the current mean (``sigma_t = 1``: exactly the ProMP covariance).  The
*covariance is never adapted* (guess: only the mean is optimised by the
gradient; the distribution's shape stays the ProMP's).

Stochastic gradient (the likelihood-ratio / evolution-strategies estimator of
``grad_m E[R(mu_0 + L (m + sigma eps))]``; the estimator is standard, its
use here a guess)::

    A_k = standardise(R_k)
    g   = (1 / (K sigma_t)) sum_k A_k eps_k  -  prior_weight * m

``eps_k`` is recovered from the samples, ``eps_k = L^{-1}(theta_k - mu) /
sigma_t``, so :meth:`PROMPT.tell` accepts any samples drawn from the
current distribution.  In weight space ``L g`` is the gradient preconditioned
by ``Sigma_0`` (the natural gradient of the mean for a fixed covariance).

* ``reward_transform`` (guess): ``"rank"`` (default) replaces rewards by
  centred ranks (ties averaged; Salimans et al. 2017), invariant to any
  increasing transform of the rewards; ``"zscore"`` uses
  ``(R - mean R) / std R``, invariant to positive affine transforms.  Both
  are scaled to unit variance; equal rewards give a zero reward term.
* ``antithetic`` (guess, default True): samples come in mirrored pairs
  ``+eps, -eps`` (variance reduction).
* ``prior_weight`` (guess, default 0): the regulariser
  ``-(prior_weight / 2) m^T m = -(prior_weight / 2) (mu - mu_0)^T Sigma_0^{-1} (mu - mu_0)``
  -- a Mahalanobis penalty keeping the mean inside the ProMP's
  distribution -- in units of the standardised reward term.
* ``optimizer`` (guess): ``"sgd"`` (default, the literal "stochastic
  gradient" step ``m += learning_rate * g``, with optional heavy-ball
  ``momentum``) or ``"adam"`` (Kingma and Ba 2015, bias-corrected, ascent).
  With unit-variance weights ``A`` and a reward linear in the weights,
  ``|E g| = 1 / sigma``: ``learning_rate`` is then the whitened step length
  per update at ``sigma = 1``; the estimate's noise has norm about
  ``learning_rate sqrt(D / K) / sigma``.  The default 0.2 was chosen on the
  test suite's quadratic (D = 300, K = 40; ``docs/results/optimisers.md``),
  not taken from PROMPT.
* ``sigma_decay``/``sigma_min`` (guess): ``sigma_{t+1} = max(sigma_min,
  sigma_decay * sigma_t)``; the default ``sigma_decay = 1`` keeps the ProMP
  covariance fixed.
* No revisiting, no buffer, no expansion; :meth:`PROMPT.tell_mean` only
  records the reward of the mean.

Diagnostics: ``eta``, ``kl`` and ``ess`` are NaN, ``alpha = 1``,
``expanded = False``, ``buffer_size = 0``; ``entropy`` and ``min_eig``
are those of ``N(mu, sigma_t^2 Sigma_0)`` (``min_eig`` scales the prior's,
computed once).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import linalg, stats

from dereps.errors import CheckpointError, ConfigError, InvalidInputError
from dereps.search.base import NoRevisiting, UpdateDiagnostics, validate_batch
from dereps.search.gaussian import Gaussian

__all__ = ["PROMPTConfig", "PROMPT", "standardise_rewards"]

OPTIMIZERS = ("sgd", "adam")
REWARD_TRANSFORMS = ("rank", "zscore")


@dataclass(frozen=True)
class PROMPTConfig:
    """Configuration of :class:`PROMPT` (see the module docstring for what is a guess).

    Parameters
    ----------
    n_rollouts : int
        Samples per update ``K`` (same as REPS; paper: 100), integer >= 2.
    learning_rate : float
        Step size on the whitened mean ``m`` (prior standard deviations per
        unit of gradient; see the module docstring); finite, > 0.
    optimizer : {"sgd", "adam"}
    momentum : float
        Heavy-ball momentum of ``"sgd"``, in ``[0, 1)``.
    adam_betas : tuple of float
        ``(beta1, beta2)`` of ``"adam"``, each in ``[0, 1)``.
    adam_eps : float
        ``"adam"``'s denominator constant, > 0.
    sigma0 : float
        Initial exploration scale; samples have covariance
        ``sigma^2 Sigma_0``.  Finite, > 0.
    sigma_decay : float
        Per-update factor on sigma, in ``(0, 1]`` (1: fixed ProMP covariance).
    sigma_min : float
        Lower bound of sigma, in ``[0, sigma0]``.
    prior_weight : float
        Weight of the Mahalanobis penalty toward the prior mean, >= 0.
    reward_transform : {"rank", "zscore"}
    antithetic : bool
        Mirrored sampling.
    """

    n_rollouts: int = 100
    learning_rate: float = 0.2
    optimizer: str = "sgd"
    momentum: float = 0.0
    adam_betas: tuple[float, float] = (0.9, 0.999)
    adam_eps: float = 1e-8
    sigma0: float = 1.0
    sigma_decay: float = 1.0
    sigma_min: float = 0.0
    prior_weight: float = 0.0
    reward_transform: str = "rank"
    antithetic: bool = True

    def __post_init__(self) -> None:
        K = self.n_rollouts
        if isinstance(K, bool) or int(K) != K or K < 2:
            raise ConfigError(f"n_rollouts (K) must be an integer >= 2, got {K}")
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ConfigError(f"learning_rate must be finite and > 0, got {self.learning_rate}")
        if self.optimizer not in OPTIMIZERS:
            raise ConfigError(
                f"optimizer must be one of {', '.join(OPTIMIZERS)}; got {self.optimizer!r}"
            )
        if not (np.isfinite(self.momentum) and 0 <= self.momentum < 1):
            raise ConfigError(f"momentum must be in [0, 1), got {self.momentum}")
        b = tuple(self.adam_betas)
        if len(b) != 2 or not all(np.isfinite(x) and 0 <= x < 1 for x in b):
            raise ConfigError(f"adam_betas must be two values in [0, 1), got {self.adam_betas}")
        if not (np.isfinite(self.adam_eps) and self.adam_eps > 0):
            raise ConfigError(f"adam_eps must be finite and > 0, got {self.adam_eps}")
        if not (np.isfinite(self.sigma0) and self.sigma0 > 0):
            raise ConfigError(f"sigma0 must be finite and > 0, got {self.sigma0}")
        if not (np.isfinite(self.sigma_decay) and 0 < self.sigma_decay <= 1):
            raise ConfigError(f"sigma_decay must be in (0, 1], got {self.sigma_decay}")
        if not (np.isfinite(self.sigma_min) and 0 <= self.sigma_min <= self.sigma0):
            raise ConfigError(
                f"sigma_min must be in [0, sigma0] = [0, {self.sigma0}], got {self.sigma_min}"
            )
        if not (np.isfinite(self.prior_weight) and self.prior_weight >= 0):
            raise ConfigError(f"prior_weight must be finite and >= 0, got {self.prior_weight}")
        if self.reward_transform not in REWARD_TRANSFORMS:
            raise ConfigError(
                f"reward_transform must be one of {', '.join(REWARD_TRANSFORMS)}; "
                f"got {self.reward_transform!r}"
            )
        if not isinstance(self.antithetic, bool):
            raise ConfigError(f"antithetic must be True or False, got {self.antithetic!r}")


def standardise_rewards(rewards: ArrayLike, how: str = "rank") -> NDArray[np.float64]:
    """Rewards as gradient weights: centred ranks or z-scores, both with unit variance.

    ``"rank"``: ``rank(R) - (K + 1) / 2`` (ties averaged) divided by its
    standard deviation; ``"zscore"``: ``(R - mean R) / std R``.  Both have
    zero mean (a baseline) and unit variance, so ``learning_rate`` means the
    same for both; equal rewards give all zeros.
    """
    R = np.asarray(rewards, dtype=float)
    if how == "rank":
        u = stats.rankdata(R) - 0.5 * (R.size + 1)  # centred ranks, ties averaged
        s = u.std()
        return np.zeros_like(R) if s == 0 else u / s
    if how == "zscore":
        s = R.std()
        return np.zeros_like(R) if s == 0 else (R - R.mean()) / s
    raise ConfigError(
        f"reward transform must be one of {', '.join(REWARD_TRANSFORMS)}; got {how!r}"
    )


class PROMPT(NoRevisiting):
    """Re-implementation of PROMPT as an ask/tell optimiser (see the module docstring).

    Parameters
    ----------
    prior : Gaussian
        The ProMP's ``N(mu_0, Sigma_0)``: the initial mean and the shape of
        the sampling covariance.
    config : PROMPTConfig, optional
    """

    def __init__(self, prior: Gaussian, config: PROMPTConfig | None = None) -> None:
        self.config = config or PROMPTConfig()
        self._mu0 = np.array(prior.mean, dtype=float)
        self._L = np.array(prior.chol, dtype=float)
        self._prior = prior
        self._prior_min_eig: float | None = None
        D = self._mu0.size
        self._m = np.zeros(D)  # whitened mean offset
        self._v1 = np.zeros(D)  # momentum / Adam first moment
        self._v2 = np.zeros(D)  # Adam second moment
        self._sigma = float(self.config.sigma0)
        self._updates = 0
        self._mean_rewards: list[float] = []
        self._cache()
        self.last_diagnostics: UpdateDiagnostics | None = None

    def _cache(self) -> None:
        mean = self._mu0 + self._L @ self._m
        mean.setflags(write=False)
        self._mean = mean
        self._dist: Gaussian | None = None

    # ------------------------------------------------------------ accessors
    @property
    def dim(self) -> int:
        return int(self._mu0.size)

    @property
    def updates(self) -> int:
        return self._updates

    @property
    def mean(self) -> NDArray[np.float64]:
        """``mu_0 + L m``, shape ``(D,)``."""
        return self._mean

    @property
    def sigma(self) -> float:
        """Current exploration scale (samples have covariance ``sigma^2 Sigma_0``)."""
        return self._sigma

    @property
    def mean_rewards(self) -> tuple[float, ...]:
        """Rewards of the mean reported by :meth:`tell_mean`."""
        return tuple(self._mean_rewards)

    @property
    def distribution(self) -> Gaussian:
        """The sampling distribution ``N(mean, sigma^2 Sigma_0)``."""
        if self._dist is None:
            s = self._sigma
            self._dist = Gaussian.from_factor(self._mean, (s * s) * self._prior.cov, s * self._L)
        return self._dist

    # -------------------------------------------------------------- ask/tell
    def ask(self, rng: np.random.Generator, n: int | None = None) -> NDArray[np.float64]:
        """``n`` (default ``K``) samples of ``N(mean, sigma^2 Sigma_0)``, shape ``(n, D)``.

        With ``antithetic``, rows ``i`` and ``i + ceil(n / 2)`` are mirrored
        (for odd ``n`` the last draw has no partner).
        """
        n = self.config.n_rollouts if n is None else int(n)
        if n < 1:
            raise InvalidInputError(f"n must be >= 1, got {n}")
        if self.config.antithetic:
            h = (n + 1) // 2
            E = rng.standard_normal((h, self.dim))
            E = np.concatenate([E, -E[: n - h]])
        else:
            E = rng.standard_normal((n, self.dim))
        return self._mean + self._sigma * (E @ self._L.T)

    def tell(self, samples: ArrayLike, rewards: ArrayLike) -> UpdateDiagnostics:
        """One stochastic-gradient step of the mean from ``K`` samples and rewards.

        Parameters
        ----------
        samples : array_like, shape (K, D)
            Samples of the current distribution (e.g. from :meth:`ask`).
        rewards : array_like, shape (K,)
            Finite rewards (higher is better).

        Raises
        ------
        NonFiniteRewardError
            If a reward is NaN or inf; nothing changes.
        InvalidInputError
            On wrong shapes or non-finite samples; nothing changes.
        """
        X, R = validate_batch(samples, rewards, self.dim)
        c = self.config
        K = X.shape[0]
        s = self._sigma
        eps = linalg.solve_triangular(self._L, (X - self._mean).T, lower=True).T / s
        A = standardise_rewards(R, c.reward_transform)
        g = (A @ eps) / (K * s) - c.prior_weight * self._m  # ascent direction on m
        t = self._updates + 1
        if c.optimizer == "adam":
            b1, b2 = c.adam_betas
            v1 = b1 * self._v1 + (1 - b1) * g
            v2 = b2 * self._v2 + (1 - b2) * g * g
            step = c.learning_rate * (v1 / (1 - b1**t)) / (np.sqrt(v2 / (1 - b2**t)) + c.adam_eps)
        else:
            v1 = c.momentum * self._v1 + g
            v2 = self._v2
            step = c.learning_rate * v1
        m = self._m + step
        if not np.all(np.isfinite(m)):  # pragma: no cover - guarded by finite inputs
            raise InvalidInputError("the gradient step is not finite; nothing changed")
        self._m, self._v1, self._v2 = m, v1, v2
        self._sigma = max(c.sigma_min, c.sigma_decay * s)
        self._updates = t
        self._cache()
        new = self.distribution
        if self._prior_min_eig is None:
            self._prior_min_eig = self._prior.min_eigenvalue(exact=False)
        diag = UpdateDiagnostics.of_samples(
            t,
            R,
            entropy=new.entropy(),
            min_eig=self._sigma**2 * self._prior_min_eig,
        )
        self.last_diagnostics = diag
        return diag

    # ------------------------------------------------------------ checkpoint
    def get_state(self) -> dict[str, NDArray[np.float64]]:
        """Whitened mean, optimiser moments, sigma, counters (named arrays, no pickle)."""
        return {
            "m": self._m.copy(),
            "v1": self._v1.copy(),
            "v2": self._v2.copy(),
            "sigma": np.array(self._sigma),
            "updates": np.array(self._updates),
            "mean_rewards": np.array(self._mean_rewards, dtype=float),
            "prior_mean": self._mu0.copy(),
        }

    def set_state(self, st: dict[str, NDArray[np.float64]]) -> None:
        """Restore :meth:`get_state`'s output (bitwise).

        Raises
        ------
        CheckpointError
            If keys are missing, shapes differ or the prior is another one.
        """
        try:
            m = np.array(st["m"], dtype=float)
            v1 = np.array(st["v1"], dtype=float)
            v2 = np.array(st["v2"], dtype=float)
            sigma = float(st["sigma"])
            updates = int(st["updates"])
            mean_rewards = [float(x) for x in np.atleast_1d(st["mean_rewards"])]
            prior_mean = np.asarray(st["prior_mean"], dtype=float)
        except KeyError as e:
            raise CheckpointError(f"PROMPT state lacks {e}") from None
        D = self.dim
        if m.shape != (D,) or v1.shape != (D,) or v2.shape != (D,):
            raise CheckpointError(f"PROMPT state is for D = {m.shape}, this optimiser has D = {D}")
        if not np.array_equal(prior_mean, self._mu0):
            raise CheckpointError("PROMPT state was recorded with another prior")
        self._m, self._v1, self._v2 = m, v1, v2
        self._sigma = sigma
        self._updates = updates
        self._mean_rewards = mean_rewards
        self._cache()
