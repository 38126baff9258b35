"""Helpers of the MuJoCo backend tests: the board scene and keyframe commands."""

from __future__ import annotations

import numpy as np

from dereps.robots.rig import Rig
from dereps.rotations import quat_align, quat_conjugate, quat_exp, quat_log, quat_multiply
from dereps.sim.rollout import PoseCommand
from dereps.sim.scene import BoxObject, Grasp, Scene

# TCP pointing down with the fingers closing along world x (across the board width),
# as in tasks/grasp.toml
GRASP_QUAT = np.array([0.0, 0.70710678, 0.70710678, 0.0])
# The built-in tasks' start posture: the ready pose with the flange at -pi/4, whose TCP
# already has GRASP_QUAT (the command stays within the Panda's joint limits)
Q_START = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, -np.pi / 4])


def board_scene(mass: float = 0.3) -> Scene:
    """The board of tasks/grasp.toml: 0.05 x 0.40 x 0.02 m at (0.5, 0, 0.12), grasped at y = +-0.17."""
    board = BoxObject(
        name="board", pos=np.array([0.5, 0.0, 0.12]), quat=np.array([1.0, 0.0, 0.0, 0.0]),
        boxes=((np.zeros(3), np.array([0.025, 0.20, 0.01])),), mass=mass,
    )
    grasps = (Grasp(0, "board", 1.6, np.array([0.0, 0.17, 0.0])),
              Grasp(1, "board", 1.6, np.array([0.0, -0.17, 0.0])))
    return Scene(objects=(board,), grasps=grasps)


def keyframe_command(rig: Rig, times, positions, quat_after: np.ndarray | None, n_steps: int,
                     orient_time: float = 1.0) -> PoseCommand:
    """PCHIP through TCP key positions (keys, A, 3); orientation slerps from the initial
    TCP orientation to ``quat_after`` over ``[0, orient_time]`` (or stays)."""
    from scipy.interpolate import PchipInterpolator

    t = np.linspace(0.0, times[-1], n_steps)
    pos = PchipInterpolator(times, np.asarray(positions, float), axis=0)(t)
    _, q0 = rig.initial_tcp()
    quat = np.empty((n_steps, rig.n_arms, 4))
    s = np.clip(t / orient_time, 0.0, 1.0)
    s = s * s * (3 - 2 * s)
    for a in range(rig.n_arms):
        if quat_after is None:
            quat[:, a] = q0[a]
        else:
            d = quat_log(quat_multiply(quat_conjugate(q0[a]), quat_align(quat_after, q0[a])))
            quat[:, a] = quat_multiply(q0[a], quat_exp(s[:, None] * d))
    return PoseCommand(time=t, pos=pos[None], quat=quat[None])


def grasp_command(rig: Rig, lift: float = 0.23) -> PoseCommand:
    """Approach, grasp at t = 1.6 s (dwell 0.3 s), lift and carry the board (4 s, 101 steps)."""
    p0, _ = rig.initial_tcp()
    ys = (0.17, -0.17)
    keys_t = [0.0, 1.0, 1.6, 1.9, 2.5, 3.6, 4.0]
    keys = [p0,
            [[0.50, y, 0.20] for y in ys],
            [[0.50, y, 0.12] for y in ys],
            [[0.50, y, 0.12] for y in ys],
            [[0.51, y, 0.12 + 0.1 / 0.23 * lift] for y in ys],
            [[0.55, y, 0.12 + lift] for y in ys],
            [[0.55, y, 0.12 + lift] for y in ys]]
    return keyframe_command(rig, keys_t, keys, GRASP_QUAT, 101)
