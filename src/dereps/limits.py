"""Upper bounds: the memory and work a configuration implies, checked at validation.

Without them a typo (``--rollouts 1000000000``, ``--n-basis 10000``,
``hold = 1e9`` or ``dt = 1e-9`` in a task file) runs for minutes and ends in
a ``MemoryError``, possibly after writing a checkpoint.  Each check estimates
the largest arrays a run holds at once (float64, 8 bytes a number) and
refuses a configuration beyond :data:`MEMORY_LIMIT_BYTES` with one line that
names the value, what it implies and the limit.  The estimates are upper
bounds of the dominant arrays, not an accounting of every allocation.
"""

from __future__ import annotations

import math

from dereps.errors import ConfigError

__all__ = [
    "MAX_ROLLOUTS",
    "MAX_N_BASIS",
    "MAX_N_DEMOS",
    "MAX_SEEDS",
    "MEMORY_LIMIT_BYTES",
    "check_counts",
    "check_demonstrator",
    "check_learning",
]

#: Most rollouts ``K`` per update.
MAX_ROLLOUTS = 100_000
#: Most basis functions per DoF.
MAX_N_BASIS = 1_000
#: Most synthetic demonstrations.
MAX_N_DEMOS = 10_000
#: Most seeds of a benchmark.
MAX_SEEDS = 10_000
#: Largest estimated memory of one run's dominant arrays, bytes.
MEMORY_LIMIT_BYTES = 4 * 2**30

_F64 = 8
#: float64 numbers recorded per rollout, command step and arm (poses, joints, objects).
_ROLLOUT_NUMBERS = 48
#: D x D matrices the search holds at once (covariance, factor, previous, proposals).
_SEARCH_MATRICES = 6


def _gib(n_bytes: float) -> str:
    return f"{n_bytes / 2**30:.3g} GiB"


def _refuse(what: str, n_bytes: float, lower: str) -> ConfigError:
    return ConfigError(f"{what} needs about {_gib(n_bytes)} of memory; the limit is "
                       f"{_gib(MEMORY_LIMIT_BYTES)}: lower {lower}")


def demonstration_samples(span: float, dt: float, timing_jitter: float) -> int:
    """Most samples of one synthetic demonstration spanning ``span`` s at ``dt`` s.

    Time is stretched by at most ``(1 + timing_jitter)**2`` (the whole
    demonstration and each move or hold).
    """
    return int(math.floor(span * (1.0 + timing_jitter) ** 2 / dt)) + 1


def check_demonstrator(span: float, dt: float, timing_jitter: float, n_demos: int,
                       n_arms: int) -> None:
    """Refuse synthetic demonstrations whose poses would not fit in memory.

    Parameters
    ----------
    span : float
        First key time to the end of the last key's hold, s.
    dt : float
        Sampling period, s.
    timing_jitter : float
    n_demos, n_arms : int

    Raises
    ------
    ConfigError
        Naming ``n_demos``, ``dt`` and the span (the last ``hold``).
    """
    check_counts(rollouts=2, n_basis=2, n_demos=n_demos)
    samples = demonstration_samples(span, dt, timing_jitter)
    need = float(n_demos) * samples * n_arms * 7 * _F64
    if need > MEMORY_LIMIT_BYTES:
        raise _refuse(f"{n_demos} demonstrations of {span:g} s (to the end of the last key's "
                      f"hold) sampled every dt = {dt:g} s ({samples} samples each)", need,
                      "n_demos, the last hold or raise dt")


def check_counts(*, rollouts: int, n_basis: int, n_demos: int | None = None) -> None:
    """Refuse counts beyond :data:`MAX_ROLLOUTS`, :data:`MAX_N_BASIS`, :data:`MAX_N_DEMOS`.

    Raises
    ------
    ConfigError
        Naming the value and its valid range.
    """
    if rollouts > MAX_ROLLOUTS:
        raise ConfigError(f"rollouts (K) must be an integer in [2, {MAX_ROLLOUTS}], got {rollouts}")
    if n_basis > MAX_N_BASIS:
        raise ConfigError(f"n_basis (basis functions per DoF) must be an integer in "
                          f"[2, {MAX_N_BASIS}], got {n_basis}")
    if n_demos is not None and n_demos > MAX_N_DEMOS:
        raise ConfigError(f"n_demos must be an integer in [2, {MAX_N_DEMOS}], got {n_demos}")


def check_learning(*, rollouts: int, n_basis: int, n_arms: int, n_steps: int) -> None:
    """Refuse a learning run whose search or rollouts would not fit in memory.

    The search holds :data:`_SEARCH_MATRICES` ``D x D`` matrices
    (``D = 7 n_arms n_basis`` weights) and the ``K x D`` samples; one
    update's rollouts hold ``K x n_steps x n_arms`` records.

    Raises
    ------
    ConfigError
        Naming ``rollouts`` or ``n_basis``, the memory and the limit.
    """
    check_counts(rollouts=rollouts, n_basis=n_basis)
    D = 7 * n_arms * n_basis
    search = float(_SEARCH_MATRICES) * D * D * _F64
    samples = 2.0 * rollouts * D * _F64
    records = float(rollouts) * n_steps * n_arms * _ROLLOUT_NUMBERS * _F64
    if search + samples + records <= MEMORY_LIMIT_BYTES:
        return
    if search >= records:
        raise _refuse(f"n_basis = {n_basis} ({D} weights for {n_arms} arms, K = {rollouts})",
                      search + samples + records, "n_basis")
    raise _refuse(f"rollouts K = {rollouts} ({n_steps} steps, {n_arms} arms, {D} weights)",
                  search + samples + records, "rollouts")
