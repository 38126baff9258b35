"""Close the loop: run an export's own joint trajectories and gripper timeline on MuJoCo.

:func:`replay_export` reads what :func:`dereps.export.export_run` wrote
(``NAME_<arm>.json``: the positions and ``time_from_start`` of every arm's
``JointTrajectory``; ``NAME.csv``: the skill time of every point;
``NAME_gripper.json``: the grasp goals), builds the task from the copied
``task.toml`` (else from the run directory recorded in ``export.json``)
and executes the exported joints with
:meth:`dereps.sim.mujoco.backend.MujocoBackend.execute_joint_targets`.

The exported clock is the skill's clock warped to start and end at rest,
after a home segment (:mod:`dereps.export`).  The task's metrics are
defined at instants of the skill's own clock, so the replay maps the
task's command grid through the recorded warp (``skill_time``) to the
exported clock, samples the exported positions there (the not-a-knot cubic
spline through the exported points) and runs them on the task's grid; the
grippers close at the exported grasp times mapped back the same way.  The
home segment is not replayed: the backend starts the arms at rest at the
first setpoint, the skill's first posture.  The rollout is scored by
:func:`dereps.tasks.reward.evaluate` against the task's thresholds.
"""

from __future__ import annotations

import csv
import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dereps.errors import ExportFileError, UnknownNameError

__all__ = ["ReplayResult", "replay_export"]


@dataclass(frozen=True, eq=False)
class ReplayResult:
    """The task's verdict on an exported trajectory run on MuJoCo.

    Attributes
    ----------
    export_dir : Path
    name : str
        The trajectory replayed (``mean``, ``sample_000``, ...).
    task : str
        The task's name.
    metrics : dict of str to float
        Every metric of the task (SI units; ``joint_*_usage`` dimensionless).
    thresholds : dict of str to float
        The task's success thresholds (a metric passes at most its threshold).
    passed : dict of str to bool
        Each threshold met.
    success : bool
        Every threshold met and the rollout did not fail.
    reward : float
    failure : str
        Why the rollout failed ('' if it did not).
    grip_close : dict of int to float
        When each arm's gripper closed, s of the skill's clock.
    time : ndarray, shape (G,)
        The task's command grid, s.
    joint_pos : ndarray, shape (G, A, J)
        The joint setpoints replayed, rad (``J`` the largest joint count of
        an arm; NaN in the padding of an arm with fewer joints).
    rollout : dereps.sim.rollout.Rollout
        The MuJoCo rollout (one sample).
    """

    export_dir: Path
    name: str
    task: str
    metrics: dict[str, float]
    thresholds: dict[str, float]
    passed: dict[str, bool]
    success: bool
    reward: float
    failure: str
    grip_close: dict[int, float]
    time: NDArray[np.float64]
    joint_pos: NDArray[np.float64]
    rollout: Any


def _read_json(path: Path) -> Any:
    """A JSON file of the export through the checked reader (regular files only, size cap)."""
    from dereps.readers import read_json

    if not path.exists() and not path.is_symlink():
        raise ExportFileError(f"{path} is missing: is {path.parent} a directory written by "
                              "dereps export?")
    return read_json(path, error=ExportFileError, what="export file")


def _seconds(tfs: Any, where: str) -> float:
    try:
        return float(tfs["sec"]) + 1e-9 * float(tfs["nanosec"])
    except (TypeError, KeyError, ValueError):
        raise ExportFileError(f"{where}: time_from_start must be {{sec, nanosec}}, got {tfs!r}") from None


def _arm_trajectory(path: Path, names: list[str]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``time_from_start`` (N,) s and positions (N, n) rad of one arm's JointTrajectory JSON (n joints)."""
    msg = _read_json(path)
    if not isinstance(msg, dict) or msg.get("joint_names") != names:
        got = msg.get("joint_names") if isinstance(msg, dict) else type(msg).__name__
        raise ExportFileError(f"{path}: joint_names {got!r} are not those export.json lists, {names}")
    try:
        points = msg["points"]
        t = np.array([_seconds(p["time_from_start"], str(path)) for p in points])
        q = np.array([p["positions"] for p in points], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise ExportFileError(f"{path}: not a JointTrajectory with positions ({exc})") from None
    n = len(names)
    if q.ndim != 2 or q.shape[1] != n or t.size < 4 or np.any(np.diff(t) <= 0) \
            or not np.all(np.isfinite(q)):
        raise ExportFileError(f"{path}: expected >= 4 points of {n} finite positions at increasing "
                              f"times, got positions of shape {q.shape}")
    return t, q


def _skill_time(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``time`` and ``skill_time`` columns of ``NAME.csv``."""
    try:
        with path.open(encoding="utf-8", newline="") as f:
            rows = list(csv.reader(f))
        header = rows[0]
        i_t, i_s = header.index("time"), header.index("skill_time")
        a = np.array([[float(r[i_t]), float(r[i_s])] for r in rows[1:]])
    except FileNotFoundError:
        raise ExportFileError(f"{path} is missing") from None
    except (OSError, ValueError, IndexError) as exc:
        raise ExportFileError(f"{path}: no time and skill_time columns ({exc})") from None
    return a[:, 0], a[:, 1]


def replay_export(export_dir: str | Path, name: str = "mean", *, nthread: int | None = None
                  ) -> ReplayResult:
    """Execute an exported trajectory and its gripper timeline on MuJoCo; score it by the task.

    Parameters
    ----------
    export_dir : path
        A directory written by :func:`dereps.export.export_run`.
    name : str
        The trajectory (``export.json``'s ``trajectories``).
    nthread : int, optional
        MuJoCo rollout threads (results do not depend on it).

    Raises
    ------
    ExportFileError
        A file of the export is missing, unreadable or does not fit the
        others (joint names, times, an edited ``task.toml``).
    UnknownNameError
        ``name`` is not an exported trajectory (the message lists them).
    BackendError
        MuJoCo is not installed.
    """
    from scipy.interpolate import CubicSpline

    from dereps.errors import BackendError
    from dereps.tasks.reward import evaluate
    from dereps.tasks.spec import load_task

    out = Path(export_dir)
    manifest = _read_json(out / "export.json")
    if not isinstance(manifest, dict) or "trajectories" not in manifest:
        raise ExportFileError(f"{out}/export.json was not written by dereps export")
    if name not in manifest["trajectories"]:
        raise UnknownNameError("trajectory", name, manifest["trajectories"])
    task_file = out / str(manifest.get("task_file", "task.toml"))
    if task_file.is_file():
        digest = hashlib.sha256(task_file.read_bytes()).hexdigest()
        if manifest.get("task_sha256") not in (None, digest):
            raise ExportFileError(f"{task_file} differs from the task the export was made from "
                                  "(its SHA-256 is not export.json's task_sha256)")
        task = load_task(task_file)
    else:
        from dereps.run import load_run

        task = load_run(manifest["run_dir"], backend="kinematic").skill.task
    try:
        from dereps.sim.mujoco.backend import MujocoBackend
    except ImportError as exc:
        raise BackendError(f"replay needs MuJoCo, which is not available here ({exc})") from None

    arm_names = list(manifest["arm_names"])
    if len(arm_names) != task.n_arms:
        raise ExportFileError(f"export.json lists {len(arm_names)} arms, the task has {task.n_arms}")
    per_arm = [_arm_trajectory(out / f"{name}_{a}.json", list(manifest["joint_names"][a]))
               for a in arm_names]
    t = per_arm[0][0]
    for a, (ta, _) in zip(arm_names, per_arm, strict=True):
        if ta.shape != t.shape or np.max(np.abs(ta - t)) > 1e-9:
            raise ExportFileError(f"{name}_{a}.json has other times than {name}_{arm_names[0]}.json")
    J = max(qa.shape[1] for _, qa in per_arm)
    q = np.zeros((t.size, len(per_arm), J))  # (N, A, J), zero padding for the spline below
    mask = np.zeros((len(per_arm), J), dtype=bool)
    for i, (_, qa) in enumerate(per_arm):
        q[:, i, :qa.shape[1]] = qa
        mask[i, :qa.shape[1]] = True
    t_csv, s_csv = _skill_time(out / f"{name}.csv")
    if t_csv.shape != t.shape or np.max(np.abs(t_csv - t)) > 1e-6:
        raise ExportFileError(f"{name}.csv and {name}_{arm_names[0]}.json have other times")
    home = float(manifest["home"]["duration_s"][name])
    part = t >= home - 1e-9  # the skill part: skill time increases from 0 to the duration
    tp, sp, qp = t[part], s_csv[part], q[part]
    if np.any(np.diff(sp) <= 0):
        raise ExportFileError(f"{name}.csv: skill_time does not increase after the home segment")
    grid = np.asarray(task.time, dtype=float)
    t_grid = np.interp(grid, sp, tp)  # the task's instants on the exported clock
    q_grid = CubicSpline(tp, qp, axis=0, bc_type="not-a-knot")(t_grid)  # (G, A, J)
    q_grid[0], q_grid[-1] = qp[0], qp[-1]
    q_grid[:, ~mask] = np.nan  # the padding of an arm with fewer joints

    timeline = _read_json(out / f"{name}_gripper.json")
    grip: dict[int, float] = {}
    try:
        for i, a in enumerate(arm_names):
            for ev in timeline["arms"][a]["events"]:
                if ev["action"] == "grasp":
                    te = float(ev["time_from_start"])
                    grip[i] = min(grip.get(i, np.inf), float(np.interp(te, tp, sp)))
    except (KeyError, TypeError, ValueError) as exc:
        raise ExportFileError(f"{name}_gripper.json: not a gripper timeline ({exc})") from None

    backend = MujocoBackend(task.rig.build(), task.scene, nthread=nthread or 1)
    try:
        ro = backend.execute_joint_targets(grid, q_grid[None], grip_close=grip)
    finally:
        backend.close()
    ev_ = evaluate(task, ro)
    metrics = ev_.sample(0)
    thresholds = {k: float(v) for k, v in task.thresholds.items()}
    passed = {k: bool(metrics[k] <= v) for k, v in thresholds.items()}
    return ReplayResult(export_dir=out, name=name, task=task.name, metrics=metrics,
                        thresholds=thresholds, passed=passed, success=bool(ev_.success[0]),
                        reward=float(ev_.rewards[0]), failure=str(ro.failure[0]),
                        grip_close=grip, time=grid, joint_pos=q_grid, rollout=ro)
