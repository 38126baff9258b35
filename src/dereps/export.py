"""Export a learned skill as joint trajectories a real robot can run.

:func:`export_run` reads a finished run directory (:func:`dereps.run.load_run`),
samples its skill (the learned mean and optionally ``N`` draws from the
final search distribution) at a fixed rate (default 1 kHz, the Franka
control rate), solves every arm's joint trajectory with the IK the backends
use (:func:`dereps.robots.joint_trajectory.joint_trajectory`) and writes,
per trajectory ``NAME`` (``mean``, ``sample_000``, ...):

``NAME.csv``       ``time`` (s), then every joint's position (``{joint}_pos``, rad),
                   velocity (``{joint}_vel``, rad/s) and acceleration
                   (``{joint}_acc``, rad/s^2); joints ``{arm}_panda_joint1..7``
``NAME.json``      the same as a ROS 2 ``trajectory_msgs/JointTrajectory``:
                   ``header``, ``joint_names``, ``points[{positions, velocities,
                   accelerations, effort, time_from_start{sec, nanosec}}]``
``NAME_tcp.csv``   the TCP poses followed, in the demonstration CSV layout
                   (``time, arm0_x, ..., arm0_qz, arm1_x, ...``; m, (w, x, y, z), world frame)

and ``export.json`` (what was exported from where, at which rate, the IK
residuals and any limit violation that ``force`` let through).

Nothing is written when a trajectory leaves the Panda's joint position,
velocity or acceleration limits or the IK misses a pose (the error names
the trajectory, joint, time and value), unless ``force``.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dereps.errors import ConfigError, JointLimitError, OutputDirError
from dereps.feasibility import skill_poses, uniform_times
from dereps.robots.joint_trajectory import (
    JointTrajectory,
    Violation,
    joint_trajectory,
    limit_violations,
)

__all__ = ["ExportResult", "export_run", "ros_joint_trajectory", "DEFAULT_RATE", "IK_TOL_M",
           "IK_TOL_RAD"]

#: Default sample rate of an export, Hz (Franka's control rate).
DEFAULT_RATE = 1000.0
#: IK residuals above which an exported pose counts as missed (those of the backends' IK).
IK_TOL_M = 1e-3
IK_TOL_RAD = 1e-2


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_run` wrote.

    Attributes
    ----------
    out_dir : Path
    files : tuple of Path
        Every file written (``export.json`` last).
    names : tuple of str
        The trajectories (``mean``, ``sample_000``, ...).
    n_points : int
        Samples per trajectory.
    violations : tuple of str
        Limit violations exported anyway (``force``), ``"NAME: ..."``.
    """

    out_dir: Path
    files: tuple[Path, ...]
    names: tuple[str, ...]
    n_points: int
    violations: tuple[str, ...]


def ros_joint_trajectory(traj: JointTrajectory, frame_id: str = "world") -> dict[str, Any]:
    """``traj`` as a ROS 2 ``trajectory_msgs/msg/JointTrajectory`` (a JSON-able dict)."""
    N = traj.time.size
    pos = traj.positions.reshape(N, -1)
    vel = traj.velocities.reshape(N, -1)
    acc = traj.accelerations.reshape(N, -1)
    points = []
    for i in range(N):
        sec, nanosec = divmod(int(round(float(traj.time[i]) * 1e9)), 10**9)
        points.append({"positions": pos[i].tolist(), "velocities": vel[i].tolist(),
                       "accelerations": acc[i].tolist(), "effort": [],
                       "time_from_start": {"sec": sec, "nanosec": nanosec}})
    return {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": frame_id},
            "joint_names": list(traj.joint_names), "points": points}


def _csv(header: Sequence[str], columns: Sequence[NDArray[np.float64]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in np.column_stack(columns):
        w.writerow([repr(float(x)) for x in row])
    return buf.getvalue()


def _joint_csv(traj: JointTrajectory) -> str:
    N = traj.time.size
    names = traj.joint_names
    header = ["time", *(f"{j}_pos" for j in names), *(f"{j}_vel" for j in names),
              *(f"{j}_acc" for j in names)]
    return _csv(header, [traj.time, traj.positions.reshape(N, -1), traj.velocities.reshape(N, -1),
                         traj.accelerations.reshape(N, -1)])


def _tcp_csv(traj: JointTrajectory) -> str:
    from dereps.demos.io import csv_columns

    N, A = traj.tcp_pos.shape[:2]
    poses = np.concatenate([traj.tcp_pos, traj.tcp_quat], axis=-1).reshape(N, 7 * A)
    return _csv(csv_columns(A), [traj.time, poses])


def _problems(name: str, traj: JointTrajectory) -> list[str]:
    found: list[Violation | str] = list(limit_violations(traj))
    if traj.ik_pos_error > IK_TOL_M or traj.ik_rot_error > IK_TOL_RAD:
        found.append(f"the IK misses a TCP pose by {traj.ik_pos_error:.3g} m, "
                     f"{traj.ik_rot_error:.3g} rad (tolerance {IK_TOL_M:g} m, {IK_TOL_RAD:g} rad)")
    return [f"{name}: {v}" for v in found]


def export_run(run_dir: str | Path, out_dir: str | Path, *, rate: float = DEFAULT_RATE,
               samples: int = 0, seed: int = 0, force: bool = False) -> ExportResult:
    """Write the joint trajectories of a run's learned skill (see the module docstring).

    Parameters
    ----------
    run_dir : path
        A finished run directory (``dereps learn`` or :func:`dereps.learn.learn`).
    out_dir : path
        Created if missing; must hold no other files unless ``force``.
    rate : float
        Samples per second, Hz, in (0, 10000].
    samples : int
        Draws from the run's final search distribution to export besides
        the mean (>= 0), drawn from ``numpy.random.default_rng(seed)``.
    seed : int
        Seed of those draws (>= 0).
    force : bool
        Export trajectories that violate the joint limits (they are listed
        in ``export.json``), and write into a directory that holds files.

    Raises
    ------
    JointLimitError
        A trajectory leaves the joint position, velocity or acceleration
        limits, or the IK misses one of its poses (without ``force``).
    OutputDirError
        ``out_dir`` is a file, or holds files (without ``force``).
    ConfigError
        Bad ``rate``, ``samples`` or ``seed``.
    CheckpointError
        ``run_dir`` is not a finished run.
    """
    from dereps.checkpoint import atomic_write_text
    from dereps.run import load_run
    from dereps.search import Gaussian

    for name, v in (("samples", samples), ("seed", seed)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ConfigError(f"{name} must be an integer >= 0, got {v!r}")
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not (0 < rate <= 10000):
        raise ConfigError(f"rate must be a number in (0, 10000] Hz, got {rate!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputDirError(f"export directory {out} exists and is not a directory")
    if out.is_dir() and any(not p.name.startswith(".") for p in out.iterdir()) and not force:
        raise OutputDirError(f"export directory {out} already holds files; pass --force to "
                             "overwrite them")
    run = load_run(run_dir, backend="kinematic")  # only the rig and the ProMP are used
    W = [run.mean]
    if samples:
        W += list(Gaussian(run.mean, run.cov).sample(np.random.default_rng(int(seed)), int(samples)))
    names = ["mean", *(f"sample_{i:03d}" for i in range(int(samples)))]
    t = uniform_times(run.skill.task.duration, float(rate))
    pos, quat = skill_poses(run.skill, np.array(W), t)
    rig = run.skill.backend.rig
    trajs = [joint_trajectory(rig, t, pos[k], quat[k]) for k in range(len(W))]
    problems = [p for name, tr in zip(names, trajs, strict=True) for p in _problems(name, tr)]
    if problems and not force:
        shown = "; ".join(problems[:10])
        more = "" if len(problems) <= 10 else f" (+{len(problems) - 10} more)"
        raise JointLimitError(
            f"the skill of {run_dir} cannot be run as exported: {shown}{more}; nothing was "
            "written (a longer task duration slows the skill down; --force exports it anyway)"
        )
    files = []
    for name, tr in zip(names, trajs, strict=True):
        files.append(atomic_write_text(out / f"{name}.csv", _joint_csv(tr)))
        files.append(atomic_write_text(out / f"{name}.json", json.dumps(ros_joint_trajectory(tr)) + "\n"))
        files.append(atomic_write_text(out / f"{name}_tcp.csv", _tcp_csv(tr)))
    manifest = {
        "run_dir": str(run_dir), "task": run.skill.task.name, "method": run.summary.get("method"),
        "rate_hz": float(rate), "duration_s": float(t[-1]), "n_points": int(t.size),
        "trajectories": names, "samples_seed": int(seed) if samples else None,
        "joint_names": list(trajs[0].joint_names),
        "ik_pos_error_max_m": max(tr.ik_pos_error for tr in trajs),
        "ik_rot_error_max_rad": max(tr.ik_rot_error for tr in trajs),
        "limits": "Panda joint position, velocity and acceleration (dereps.robots.panda)",
        "violations": problems,
    }
    files.append(atomic_write_text(out / "export.json", json.dumps(manifest, indent=1) + "\n"))
    return ExportResult(out, tuple(files), tuple(names), int(t.size), tuple(problems))
