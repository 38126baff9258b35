"""A synthetic, human-like demonstrator, independent of any task.

Given a sequence of key poses of all arms (for instance approach, grasp, lift,
place), :func:`demonstrate` produces demonstrations that move smoothly from
key to key the way a human teacher would, and with a human's imperfections:

* **minimum-jerk motion** between consecutive key poses: positions follow
  ``p(tau) = p_k + (p_{k+1} - p_k) s(tau)`` with the quintic profile
  ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (zero velocity and acceleration at
  both ends), orientations follow the slerp
  ``q(tau) = q_k exp(s(tau) log(q_k^* q_{k+1}))`` with the same profile;
  at a key pose the arms dwell for its ``hold``;
* **timing variability**: every demonstration's duration is scaled by
  ``g = 1 + U(-j, j)`` and every move and hold additionally by
  ``1 + U(-j, j)`` (``j = timing_jitter``); the arms of one demonstration
  share the timing (they are demonstrated together);
* a **systematic bias**: every key pose of every arm is displaced by
  ``bias_pos`` metres in a random direction and rotated by ``bias_rot``
  radians about a random axis, drawn once per call (so once per seed) and
  shared by all demonstrations, so that their mean misses the key poses;
* **key pose noise** per demonstration: isotropic Gaussian position offsets
  with standard deviation ``key_pos_noise`` per axis and rotations by
  ``exp(omega)`` with ``omega ~ N(0, key_rot_noise^2 I_3)`` (world frame);
* **smooth path noise** on the positions of every move:
  ``n(tau) = (4 tau (1 - tau))^3 sum_{m=1}^{3} a_m sin(m pi tau + phi_m)``
  with ``a_m ~ N(0, 2 path_noise^2 / 3)`` and ``phi_m ~ U(0, 2 pi)`` per arm
  and axis; its standard deviation at mid-move is ``path_noise`` and it
  vanishes, with its first two derivatives, at the key instants, so the
  demonstrations pass exactly through their (noisy, biased) key poses and
  stay twice continuously differentiable;
* optionally, **a carried object** (``carry_from``): from the first key at or
  after ``carry_from`` on, the arms hold one rigid object (a board carried
  with both hands), so their poses are no longer independent.  Every later
  key pose of arm ``a`` follows arm 0's realised motion rigidly,
  ``p_a(k) = p_0(k) + R_k (p_a(c) - p_0(c))`` and ``q_a(k) = R_k q_a(c)``
  with ``R_k = q_0(k) q_0(c)^*`` (``c`` the first carried key), plus a small
  per-arm grip compliance (``carry_pos_noise`` m and ``carry_rot_noise`` rad
  per axis, every arm independently); the path noise of the carried moves
  is arm 0's for every arm.  The noise, bias and timing of the carry are
  therefore common to the arms, as they are when a human carries a board:
  the demonstrations' covariance then couples the arms, and the
  demonstrations' mean still misses (its attitude error is the common bias
  and noise).  The nominal keys after ``c`` must be such a carry (checked,
  1 mm / 1 mrad).  Between keys each arm is interpolated as above, so a
  carried turn by ``theta`` with the arms ``r`` apart departs from rigidity
  by about ``r theta^2 / 8`` mid-move (4 um for 10 mrad and 0.34 m).

Each demonstration starts at ``keys[0].time`` and is sampled every ``dt``
seconds until the end of the last key's hold (the final sample lies less
than ``dt`` before it).  All randomness comes from the ``Generator`` passed in,
in a fixed order (bias first, then each demonstration in turn), so the same
seed gives identical demonstrations and the first ``n`` demonstrations do not
depend on ``n_demos``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.demos.demonstration import Demonstration
from dereps.errors import ConfigError, InvalidInputError
from dereps.limits import check_demonstrator
from dereps.rotations import quat_align, quat_angle, quat_conjugate, quat_exp, quat_multiply, rotate

__all__ = ["KeyPose", "DemonstratorConfig", "DemonstratorSpec", "demonstrate", "min_jerk"]

_N_HARMONICS = 3


@dataclass(frozen=True, eq=False)
class KeyPose:
    """Poses of all arms at one key instant of a skill.

    Attributes
    ----------
    time : float
        Nominal time of the key instant, seconds.
    pos : ndarray, shape (A, 3)
        World TCP positions of the ``A`` arms, metres.  A ``(3,)`` array is
        taken as one arm.
    quat : ndarray, shape (A, 4)
        World TCP orientations, quaternions (w, x, y, z); normalised here.
        A ``(4,)`` array is taken as one arm.
    hold : float
        Seconds to dwell at the key pose before moving on (``>= 0``).

    Raises
    ------
    InvalidInputError
        Wrong shapes, non-finite values, zero-norm quaternions, negative hold.
    """

    time: float
    pos: NDArray[np.float64]
    quat: NDArray[np.float64]
    hold: float = 0.0

    def __post_init__(self) -> None:
        t = _finite_scalar(self.time, "KeyPose.time")
        hold = _finite_scalar(self.hold, "KeyPose.hold")
        if hold < 0:
            raise InvalidInputError(f"KeyPose.hold must be >= 0 s, got {hold}")
        pos = _float_array(self.pos, "KeyPose.pos")
        quat = _float_array(self.quat, "KeyPose.quat")
        if pos.ndim == 1:
            pos = pos[None]
        if quat.ndim == 1:
            quat = quat[None]
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 1:
            raise InvalidInputError(f"KeyPose.pos must have shape (A, 3), got {pos.shape}")
        if quat.shape != (pos.shape[0], 4):
            raise InvalidInputError(
                f"KeyPose.quat must have shape (A, 4) = ({pos.shape[0]}, 4), got {quat.shape}"
            )
        norm = np.linalg.norm(quat, axis=-1, keepdims=True)
        if np.any(norm < 1e-6):
            raise InvalidInputError("KeyPose.quat has a quaternion of zero norm")
        quat = quat / norm
        pos.setflags(write=False)
        quat.setflags(write=False)
        object.__setattr__(self, "time", t)
        object.__setattr__(self, "hold", hold)
        object.__setattr__(self, "pos", pos)
        object.__setattr__(self, "quat", quat)

    @property
    def n_arms(self) -> int:
        return int(self.pos.shape[0])


@dataclass(frozen=True)
class DemonstratorConfig:
    """Parameters of the synthetic demonstrator (see the module docstring).

    Attributes
    ----------
    n_demos : int
        Number of demonstrations, ``>= 2``.
    dt : float
        Sampling period of each demonstration, s, in ``(0, 1]``.
    timing_jitter : float
        ``j`` in ``[0, 0.5]``: relative half-width of the uniform per-demo
        time scaling and of the per-move/per-hold jitter.
    key_pos_noise : float
        Standard deviation per axis of the key position offsets, m, ``[0, 1]``.
    key_rot_noise : float
        Standard deviation per axis of the key rotation vector offsets, rad,
        ``[0, 1]``.
    bias_pos : float
        Length of the systematic key position bias, m, ``[0, 1]``.
    bias_rot : float
        Angle of the systematic key orientation bias, rad, ``[0, 1]``.
    path_noise : float
        Standard deviation per axis of the smooth path noise at mid-move, m,
        ``[0, 1]``; zero at the key instants.
    carry_from : float or None
        Time, s, from which the arms carry one object rigidly (see the module
        docstring); None: the arms move independently.  Has no effect with
        one arm.
    carry_pos_noise : float
        Per-arm grip compliance while carrying, position std per axis, m, ``[0, 1]``.
    carry_rot_noise : float
        Per-arm grip compliance while carrying, rotation std per axis, rad, ``[0, 1]``.

    Raises
    ------
    ConfigError
        A value is of the wrong type or outside its range (the message names
        the field and the range).
    """

    n_demos: int = 30
    dt: float = 0.02
    timing_jitter: float = 0.07
    key_pos_noise: float = 0.006
    key_rot_noise: float = 0.01
    bias_pos: float = 0.012
    bias_rot: float = 0.01
    path_noise: float = 0.002
    carry_from: float | None = None
    carry_pos_noise: float = 0.001
    carry_rot_noise: float = 0.002

    def __post_init__(self) -> None:
        cf = self.carry_from
        if cf is not None:
            if isinstance(cf, (bool, np.bool_)) or not isinstance(cf, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(float(cf)):
                raise ConfigError(f"carry_from must be a finite time in s or None, got {cf!r}")
            object.__setattr__(self, "carry_from", float(cf))
        n = self.n_demos
        if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or n < 2:
            raise ConfigError(f"n_demos must be an integer >= 2, got {n!r}")
        object.__setattr__(self, "n_demos", int(n))
        ranges = {
            "dt": (0.0, 1.0, False),
            "timing_jitter": (0.0, 0.5, True),
            "key_pos_noise": (0.0, 1.0, True),
            "key_rot_noise": (0.0, 1.0, True),
            "bias_pos": (0.0, 1.0, True),
            "bias_rot": (0.0, 1.0, True),
            "path_noise": (0.0, 1.0, True),
            "carry_pos_noise": (0.0, 1.0, True),
            "carry_rot_noise": (0.0, 1.0, True),
        }
        units = {"dt": "s", "key_rot_noise": "rad", "bias_rot": "rad", "timing_jitter": "",
                 "carry_rot_noise": "rad"}
        for name, (lo, hi, closed_lo) in ranges.items():
            v = getattr(self, name)
            interval = f"{'[' if closed_lo else '('}{lo:g}, {hi:g}]"
            unit = units.get(name, "m")
            valid = f"{interval}{' ' + unit if unit else ''}"
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ConfigError(f"{name} must be a number in {valid}, got {v!r}")
            v = float(v)
            ok = math.isfinite(v) and (lo <= v if closed_lo else lo < v) and v <= hi
            if not ok:
                raise ConfigError(f"{name} must be in {valid}, got {v!r}")
            object.__setattr__(self, name, v)


_DEFAULT_CONFIG = DemonstratorConfig()
_CONFIG_FIELDS = frozenset(f.name for f in dataclasses.fields(DemonstratorConfig))


@dataclass(frozen=True, eq=False)
class DemonstratorSpec:
    """A synthetic demonstrator: its key poses and its parameters.

    What a task file's ``[demonstrator]`` table describes
    (:attr:`dereps.tasks.spec.TaskSpec.demonstrator`), in the demonstrator's
    own types, so that the task and :func:`demonstrate` share one
    configuration.

    Attributes
    ----------
    keys : tuple of KeyPose
        At least 2, as :func:`demonstrate` needs them.
    config : DemonstratorConfig

    Raises
    ------
    InvalidInputError
        Invalid keys (see :func:`demonstrate`).
    ConfigError
        ``config`` is not a :class:`DemonstratorConfig`.
    """

    keys: tuple[KeyPose, ...]
    config: DemonstratorConfig = _DEFAULT_CONFIG

    def __post_init__(self) -> None:
        object.__setattr__(self, "keys", _check_keys(self.keys))
        if not isinstance(self.config, DemonstratorConfig):
            raise ConfigError(
                f"config must be a DemonstratorConfig, got {type(self.config).__name__}"
            )

    def demonstrate(
        self, rng: np.random.Generator, n_demos: int | None = None
    ) -> tuple[Demonstration, ...]:
        """:func:`demonstrate` with these keys and parameters (``n_demos`` overrides the config's)."""
        cfg = self.config if n_demos is None else dataclasses.replace(self.config, n_demos=n_demos)
        return demonstrate(self.keys, rng, cfg)

    def __getattr__(self, name: str) -> Any:
        # the parameters were attributes of the spec itself before they were one config
        if name in _CONFIG_FIELDS:
            from dereps.deprecation import warn_moved

            warn_moved(f"DemonstratorSpec.{name}", f"DemonstratorSpec.config.{name}")
            return getattr(self.config, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


def min_jerk(tau: ArrayLike) -> NDArray[np.float64]:
    """Minimum-jerk profile ``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` for ``tau`` in [0, 1]."""
    x = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    return x**3 * (10.0 + x * (-15.0 + 6.0 * x))


def demonstrate(
    keys: Sequence[KeyPose],
    rng: np.random.Generator,
    config: DemonstratorConfig = _DEFAULT_CONFIG,
) -> tuple[Demonstration, ...]:
    """Generate human-like demonstrations through a sequence of key poses.

    Parameters
    ----------
    keys : sequence of KeyPose
        At least 2 key poses, all with the same arm count ``A``, with
        ``keys[i].time + keys[i].hold < keys[i + 1].time`` (every move takes
        a positive time).  Consecutive key orientations should differ by less
        than 180 degrees; they are interpolated the short way.
    rng : numpy.random.Generator
        The only source of randomness.
    config : DemonstratorConfig
        Demonstrator parameters.

    Returns
    -------
    tuple of Demonstration, length ``config.n_demos``
        Each with ``time (T_i,)`` s from ``keys[0].time`` in steps of
        ``config.dt`` and ``poses (T_i, A, 7)``; quaternions unit and sign
        continuous in time and consistent across demonstrations.  ``T_i``
        varies with the timing jitter.

    Raises
    ------
    InvalidInputError
        Invalid keys or ``rng``, or ``dt`` too coarse for the key times.
    ConfigError
        ``config`` is not a :class:`DemonstratorConfig`.
    """
    _, _, plans = _sample_plans(keys, rng, config)
    return tuple(_render(plan, config.dt) for plan in plans)


# ---------------------------------------------------------------------------
# internals (the tests use _sample_plans / _evaluate to know the key instants)
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Plan:
    """One demonstration before sampling.

    ``arrive`` (n,) and ``depart`` (n,) are the key instants in s (``depart =
    arrive + hold``); ``pos`` (n, A, 3) m and ``quat`` (n, A, 4) the realised
    key poses; ``amp`` and ``phase`` (n - 1, 3, A, 3) the path noise.
    """

    arrive: NDArray[np.float64]
    depart: NDArray[np.float64]
    pos: NDArray[np.float64]
    quat: NDArray[np.float64]
    amp: NDArray[np.float64]
    phase: NDArray[np.float64]

    @property
    def end(self) -> float:
        return float(self.depart[-1])


def _finite_scalar(value: object, name: str) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(
        value, (int, float, np.integer, np.floating)
    ):
        raise InvalidInputError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidInputError(f"{name} must be finite, got {v}")
    return v


def _float_array(value: ArrayLike, name: str) -> NDArray[np.float64]:
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} is not numeric: {exc}") from None
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{name} contains NaN or inf")
    return arr


def _check_keys(keys: Sequence[KeyPose]) -> tuple[KeyPose, ...]:
    keys = tuple(keys)
    if len(keys) < 2:
        raise InvalidInputError(f"need at least 2 key poses, got {len(keys)}")
    for i, k in enumerate(keys):
        if not isinstance(k, KeyPose):
            raise InvalidInputError(f"keys[{i}] is a {type(k).__name__}, not a KeyPose")
    arms = {k.n_arms for k in keys}
    if len(arms) != 1:
        counts = ", ".join(f"{i}: {k.n_arms}" for i, k in enumerate(keys))
        raise InvalidInputError(f"key poses have different arm counts ({counts})")
    for i in range(len(keys) - 1):
        a, b = keys[i], keys[i + 1]
        if not a.time + a.hold < b.time:
            raise InvalidInputError(
                f"keys[{i + 1}].time = {b.time} s must be after keys[{i}].time + hold = "
                f"{a.time + a.hold} s"
            )
    return keys


def _random_unit(rng: np.random.Generator, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """Uniformly random unit 3-vectors, shape ``shape + (3,)``."""
    v = rng.standard_normal(shape + (3,))
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


def _sample_plans(
    keys: Sequence[KeyPose],
    rng: np.random.Generator,
    config: DemonstratorConfig = _DEFAULT_CONFIG,
) -> tuple[NDArray[np.float64], NDArray[np.float64], list[_Plan]]:
    """Draw the bias and every demonstration's plan.

    Returns
    -------
    bias_pos : ndarray, shape (n, A, 3)
        Systematic position offset of each key and arm, m.
    bias_rot : ndarray, shape (n, A, 3)
        Systematic rotation vector of each key and arm, rad (world frame).
    plans : list of _Plan, length ``config.n_demos``
    """
    keys = _check_keys(keys)
    if not isinstance(rng, np.random.Generator):
        raise InvalidInputError(
            f"rng must be a numpy.random.Generator (np.random.default_rng(seed)), "
            f"got {type(rng).__name__}"
        )
    if not isinstance(config, DemonstratorConfig):
        raise ConfigError(f"config must be a DemonstratorConfig, got {type(config).__name__}")
    c = config
    n, n_arms = len(keys), keys[0].n_arms
    nominal_pos = np.stack([k.pos for k in keys])  # (n, A, 3)
    nominal_quat = np.stack([k.quat for k in keys])  # (n, A, 4)
    for i in range(1, n):  # sign chain: consecutive nominal keys in one hemisphere
        nominal_quat[i] = quat_align(nominal_quat[i], nominal_quat[i - 1])
    holds = np.array([k.hold for k in keys])
    moves = np.array([keys[i + 1].time - keys[i].time - keys[i].hold for i in range(n - 1)])
    j = c.timing_jitter

    # worst case: everything compressed by (1 - j)^2; still need 2 samples
    if (moves.sum() + holds.sum()) * (1.0 - j) ** 2 < c.dt:
        raise InvalidInputError(
            f"dt = {c.dt} s is too coarse for key poses spanning "
            f"{moves.sum() + holds.sum():g} s"
        )
    # and fine enough to fit in memory (hold = 1e9 or dt = 1e-9 would not)
    check_demonstrator(float(moves.sum() + holds.sum()), c.dt, j, c.n_demos, n_arms)

    carry = None  # index of the first carried key
    if c.carry_from is not None and n_arms >= 2:
        later = [i for i, k in enumerate(keys) if k.time >= c.carry_from - 1e-12]
        if not later or later[0] == n - 1:
            times = ", ".join(f"{k.time:g}" for k in keys)
            raise InvalidInputError(
                f"carry_from = {c.carry_from:g} s must be at or before the time of a key pose "
                f"that is not the last (key times: {times} s)"
            )
        carry = later[0]
        # the nominal keys must themselves be a rigid carry led by arm 0
        p_pred, q_pred = _rigid_carry(carry, nominal_pos, nominal_quat)
        dp = np.linalg.norm(p_pred - nominal_pos[carry + 1:], axis=-1)
        dq = quat_angle(q_pred, nominal_quat[carry + 1:])
        if dp.max() > 1e-3 or dq.max() > 1e-3:
            k, a = np.unravel_index(int(np.argmax(np.maximum(dp / 1e-3, dq / 1e-3))), dp.shape)
            raise InvalidInputError(
                f"carry_from = {c.carry_from:g} s: key {carry + 1 + k} of arm {a} is not a rigid "
                f"carry of the key at {keys[carry].time:g} s ({dp[k, a] * 1e3:.2f} mm, "
                f"{dq[k, a] * 1e3:.2f} mrad off; at most 1 mm and 1 mrad): the arms holding one "
                f"object must keep their relative poses"
            )

    bias_pos = c.bias_pos * _random_unit(rng, (n, n_arms))
    bias_rot = c.bias_rot * _random_unit(rng, (n, n_arms))
    biased_quat = quat_multiply(quat_exp(bias_rot), nominal_quat)

    plans = []
    for _ in range(c.n_demos):
        g = 1.0 + rng.uniform(-j, j)
        move = moves * g * (1.0 + rng.uniform(-j, j, size=n - 1))
        hold = holds * g * (1.0 + rng.uniform(-j, j, size=n))
        pos = nominal_pos + bias_pos + rng.normal(0.0, 1.0, (n, n_arms, 3)) * c.key_pos_noise
        omega = rng.normal(0.0, 1.0, (n, n_arms, 3)) * c.key_rot_noise
        quat = quat_align(quat_multiply(quat_exp(omega), biased_quat), nominal_quat)
        amp = rng.normal(0.0, 1.0, (n - 1, _N_HARMONICS, n_arms, 3)) * (
            c.path_noise * math.sqrt(2.0 / _N_HARMONICS)
        )
        phase = rng.uniform(0.0, 2.0 * math.pi, (n - 1, _N_HARMONICS, n_arms, 3))
        if carry is not None:
            pos, quat, amp, phase = _carry(carry, pos, quat, amp, phase, rng, c)
            quat = quat_align(quat, nominal_quat)
        arrive = np.empty(n)
        depart = np.empty(n)
        arrive[0] = keys[0].time
        for i in range(n):
            depart[i] = arrive[i] + hold[i]
            if i + 1 < n:
                arrive[i + 1] = depart[i] + move[i]
        plans.append(_Plan(arrive, depart, pos, quat, amp, phase))
    return bias_pos, bias_rot, plans


def _rigid_carry(
    c: int, pos: NDArray[np.float64], quat: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Key poses ``(n - c - 1, A, 3|4)`` after key ``c`` if every arm follows arm 0 rigidly.

    ``p_a(k) = p_0(k) + R_k (p_a(c) - p_0(c))`` and ``q_a(k) = R_k q_a(c)`` with
    ``R_k = q_0(k) q_0(c)^*``, from keys ``pos`` (n, A, 3) and ``quat`` (n, A, 4).
    """
    R = quat_multiply(quat[c + 1:, :1], quat_conjugate(quat[c : c + 1, :1]))  # (m, 1, 4)
    return pos[c + 1:, :1] + rotate(R, pos[c] - pos[c, :1]), quat_multiply(R, quat[c])


def _carry(
    c: int,
    pos: NDArray[np.float64],
    quat: NDArray[np.float64],
    amp: NDArray[np.float64],
    phase: NDArray[np.float64],
    rng: np.random.Generator,
    config: DemonstratorConfig,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Make the keys after ``c`` a rigid carry led by arm 0 (module docstring).

    ``pos`` (n, A, 3), ``quat`` (n, A, 4), ``amp``/``phase`` (n - 1, H, A, 3)
    are one demonstration's realised keys and path noise; new arrays are returned.
    """
    pos, quat, amp, phase = pos.copy(), quat.copy(), amp.copy(), phase.copy()
    n, n_arms = pos.shape[:2]
    later = np.arange(c + 1, n)
    pos[later], quat[later] = _rigid_carry(c, pos, quat)
    m = later.size
    pos[later] += rng.normal(0.0, 1.0, (m, n_arms, 3)) * config.carry_pos_noise
    quat[later] = quat_multiply(quat_exp(rng.normal(0.0, 1.0, (m, n_arms, 3)) * config.carry_rot_noise),
                                quat[later])
    amp[c:] = amp[c:, :, :1]  # the carried moves share arm 0's path noise
    phase[c:] = phase[c:, :, :1]
    return pos, quat, amp, phase


def _log_unflipped(d: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation vector of ``d`` (..., 4) *without* choosing the short way.

    ``q_k exp(log(q_k^* q_{k+1}))`` must equal ``q_{k+1}`` itself (not
    ``-q_{k+1}``) for the interpolated quaternions to be sign continuous.
    """
    v = d[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    w = d[..., :1]
    angle = 2.0 * np.arctan2(s, w)  # in [0, 2 pi]
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0 / np.maximum(w, 1e-12))
    return v * scale


def _evaluate(plan: _Plan, t: NDArray[Any]) -> NDArray[np.float64]:
    """Poses (len(t), A, 7) of a plan at times ``t`` (s)."""
    n = plan.arrive.shape[0]
    i = np.clip(np.searchsorted(plan.arrive, t, side="right") - 1, 0, n - 1)
    seg = np.minimum(i, n - 2)
    moving = (t > plan.depart[i]) & (i < n - 1)
    duration = plan.arrive[seg + 1] - plan.depart[seg]
    tau = np.where(moving, np.clip((t - plan.depart[seg]) / duration, 0.0, 1.0), 0.0)
    s = min_jerk(tau)[:, None, None]  # (N, 1, 1)
    nxt = np.minimum(i + 1, n - 1)
    p0, p1 = plan.pos[i], plan.pos[nxt]
    window = (4.0 * tau * (1.0 - tau)) ** 3  # (N,)
    k = np.arange(1, _N_HARMONICS + 1)[None, :, None, None]
    waves = plan.amp[seg] * np.sin(k * math.pi * tau[:, None, None, None] + plan.phase[seg])
    noise = window[:, None, None] * waves.sum(axis=1)  # (N, A, 3)
    pos = p0 + (p1 - p0) * s + noise
    q0 = plan.quat[i]
    rel = _log_unflipped(quat_multiply(quat_conjugate(q0), plan.quat[nxt]))
    quat = quat_multiply(q0, quat_exp(rel * s))
    return np.concatenate([pos, quat], axis=-1)


def _render(plan: _Plan, dt: float) -> Demonstration:
    t0 = float(plan.arrive[0])
    n_steps = int(math.floor((plan.end - t0) / dt + 1e-9)) + 1
    t = t0 + dt * np.arange(n_steps)
    return Demonstration.from_arrays(t, _evaluate(plan, t))
