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
    "MAX_PRIOR_SCALE",
    "MAX_SEARCH_POS_STD",
    "MAX_SEARCH_ROT_STD",
    "MAX_KEY_INSTANTS",
    "MAX_FPS",
    "MAX_RENDER_PIXELS",
    "MAX_EXPORT_RATE",
    "check_counts",
    "check_bound",
    "check_key_instants",
    "check_export",
    "check_render",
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
#: Largest ``prior_scale`` (the prior's standard deviation multiplier; squared, so a
#: huge value overflows a float).
MAX_PRIOR_SCALE = 1e3
#: Largest ``search_pos_std``, m (the added TCP position spread at the key instants).
MAX_SEARCH_POS_STD = 10.0
#: Largest ``search_rot_std``, rad (the added TCP orientation spread at the key instants).
MAX_SEARCH_ROT_STD = math.pi
#: Most key instants of a task-shaped search space (``search_spacing`` over the
#: ``[attitude]`` window, plus the targets).
MAX_KEY_INSTANTS = 10_000
#: Most frames per second of a rendered animation (``dereps render --fps``).
MAX_FPS = 240
#: Most pixels of one rendered frame (``width x height``: 4K).
MAX_RENDER_PIXELS = 3840 * 2160
#: Highest export sample rate, Hz (``dereps export --rate``; Franka's control rate is 1 kHz).
MAX_EXPORT_RATE = 10_000.0

_F64 = 8
#: float64 numbers an export holds per point, joint and trajectory (positions, velocities,
#: accelerations, jerks, the spline's four derivatives, the warp's and home's pieces, TCP).
_EXPORT_NUMBERS = 24
#: Bytes of text and Python objects per point and joint of the one file an export builds at a
#: time (a JointTrajectory's JSON lists: three numbers per joint and point, combined and per arm).
_EXPORT_TEXT_BYTES = 256
#: Bytes of one rendered RGB frame per pixel, as the animation writer holds every frame.
_FRAME_BYTES = 3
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


def check_bound(name: str, value: float, hi: float, *, lo: float = 0.0, lo_open: bool = False,
                unit: str = "") -> float:
    """Refuse ``value`` outside ``[lo, hi]`` (``(lo, hi]`` if ``lo_open``); NaN is outside.

    Raises
    ------
    ConfigError
        ``"{name} must be a number in [lo, hi], got value"``.
    """
    v = float(value)
    if not (math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi):
        interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise ConfigError(f"{name} must be a number in {interval}{unit}, got {value!r}")
    return v


def check_key_instants(n: int, spacing: float, window: float) -> None:
    """Refuse a task-shaped search space of more than :data:`MAX_KEY_INSTANTS` key instants.

    Parameters
    ----------
    n : int
        Key instants ``search_spacing`` puts in the ``[attitude]`` window (and targets).
    spacing : float
        ``search_spacing``, s.
    window : float
        Length of the ``[attitude]`` window, s.

    Raises
    ------
    ConfigError
        Naming ``search_spacing``, the count and the limit.
    """
    if n > MAX_KEY_INSTANTS:
        raise ConfigError(f"search_spacing = {spacing:g} s puts {n:.3g} key instants in the "
                          f"task's {window:g} s [attitude] window; the limit is "
                          f"{MAX_KEY_INSTANTS}: raise search_spacing to at least "
                          f"{window / (MAX_KEY_INSTANTS - 2):.3g} s")


def check_export(*, n_trajectories: int, n_points: int, n_joints: int) -> None:
    """Refuse an export whose trajectories would not fit in memory.

    Every trajectory is computed (and checked against the joint limits)
    before any file is written: ``n_trajectories x n_points x n_joints x``
    :data:`_EXPORT_NUMBERS` numbers, plus the text of the file being written.

    Raises
    ------
    ConfigError
        Naming ``--samples`` or ``--rate``, the memory and the limit.
    """
    arrays = float(n_trajectories) * n_points * n_joints * _EXPORT_NUMBERS * _F64
    text = float(n_points) * n_joints * _EXPORT_TEXT_BYTES
    need = arrays + text
    if need <= MEMORY_LIMIT_BYTES:
        return
    if n_trajectories > 1 and arrays > text:
        raise _refuse(f"an export of {n_trajectories} trajectories (--samples "
                      f"{n_trajectories - 1}) of {n_points} points", need, "--samples")
    raise _refuse(f"an export of {n_points} points per trajectory (the --rate times the "
                  "duration)", need, "--rate")


def check_render(*, duration: float, fps: int, width: int, height: int) -> None:
    """Refuse an animation beyond :data:`MAX_FPS`, :data:`MAX_RENDER_PIXELS` or the memory limit.

    Raises
    ------
    ConfigError
        Naming ``fps``, ``width``/``height`` or, for the memory, the frames.
    """
    for name, v in (("fps", fps), ("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"{name} must be an integer >= 1, got {v!r}")
    if fps > MAX_FPS:
        raise ConfigError(f"fps must be an integer in [1, {MAX_FPS}], got {fps}")
    if width * height > MAX_RENDER_PIXELS:
        raise ConfigError(f"width x height must be at most {MAX_RENDER_PIXELS} pixels (4K), got "
                          f"{width} x {height}")
    frames = math.ceil(duration * fps) + 1
    need = float(frames) * width * height * _FRAME_BYTES
    if need > MEMORY_LIMIT_BYTES:
        raise _refuse(f"{frames} frames of {width} x {height} ({duration:g} s at {fps} fps)",
                      need, "fps or the size")
