"""Joint command rate limiting: what the robot's controller does to a command beyond its limits.

``franka::limitRate`` (libfranka ``rate_limiting.h``) turns a joint position
stream that asks for more speed or acceleration than the joints have into
one that does not: each step's velocity is the commanded one clipped to the
speed limit and to one step of the acceleration limit from the previous
velocity.  The arm then lags the command, which is why a skill beyond the
limits fails its task on the real robot.  libfranka's limiter does not brake
ahead, so after a jump it would oscillate about the target; here the
catch-up toward a lagged command is bounded by the braking speed
``sqrt(2 a d)`` (``d`` the lag), so the limited stream settles on the
command instead.

The MuJoCo backend applies :func:`rate_limit` to the setpoint stream of every
sample whose command exceeds a limit; the kinematic backend's tracking model
saturates the same way (:func:`dereps.sim.kinematic.track_interval`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["rate_limit"]


def rate_limit(
    pos: NDArray[np.float64],
    dt: float,
    qd_max: NDArray[np.float64],
    qdd_max: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rate-limit joint position setpoints sampled every ``dt``.

    Parameters
    ----------
    pos : ndarray, shape (N, m)
        Position setpoints of ``m`` joints at ``N`` steps, rad; the joints
        start at rest at ``pos[0]``.
    dt : float
        Step, s (> 0).
    qd_max, qdd_max : ndarray, shape (m,)
        Speed (rad/s) and acceleration (rad/s^2) limit of each joint (> 0).

    Notes
    -----
    Per step ``i``: the command's own velocity ``v_ref = (pos[i] - pos[i-1])
    / dt`` plus a catch-up of the lag ``e = pos[i-1] - p`` at most ``|e| /
    dt`` and at most the discrete braking speed ``sqrt((a dt / 2)^2 + 2 a
    |e|) - a dt / 2``; then clipped to ``+-qd_max`` and to ``v_prev +-
    qdd_max dt``.

    Returns
    -------
    pos_limited : ndarray, shape (N, m)
        The setpoints the limiter passes on, rad: ``pos_limited[0] = pos[0]``,
        ``pos_limited[i] = pos_limited[i-1] + v[i] dt``.
    vel_limited : ndarray, shape (N, m)
        Their velocities ``v``, rad/s: ``|v| <= qd_max`` and
        ``|v[i] - v[i-1]| <= qdd_max dt`` at every step (``v[0] = 0``).
        Where the command is within the limits the output equals the
        command's finite differences.
    """
    N, m = pos.shape
    out = np.empty_like(pos)
    vel = np.empty_like(pos)
    out[0] = pos[0]
    vel[0] = 0.0
    dv = qdd_max * dt
    half = 0.5 * dv
    p = pos[0].copy()
    v = np.zeros(m)
    lo = np.empty(m)
    for i in range(1, N):
        e = pos[i - 1] - p  # lag behind the command
        brake = np.sqrt(half * half + 2.0 * qdd_max * np.abs(e)) - half
        catch = np.sign(e) * np.minimum(np.abs(e) / dt, brake)
        v_new = (pos[i] - pos[i - 1]) / dt + catch
        np.clip(v_new, -qd_max, qd_max, out=v_new)
        np.subtract(v, dv, out=lo)
        np.maximum(v_new, lo, out=v_new)
        np.add(v, dv, out=lo)
        np.minimum(v_new, lo, out=v_new)
        v = v_new
        p += v * dt
        out[i] = p
        vel[i] = v
    return out, vel
