"""A finished run directory read back: its configuration, policy and skill.

``dereps render`` and ``dereps export`` re-create the skill of a run from
its files alone: the configuration in ``summary.json`` (task and options),
the policy in ``policy.npz`` (weight mean and covariance) and the
demonstrations in ``demos.npz`` (they define the ProMP's layout and, for
the LfD-only baseline, the conditioned prior).  Every file is read through
the checked loader (:mod:`dereps.readers`), and the task file (at the
absolute path ``summary.json`` records) and the demonstrations are checked
against the run's SHA-256 digests.
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dereps.errors import CheckpointError, ConfigError, DerepsError, DerepsWarning

__all__ = ["FinishedRun", "load_run"]


@dataclass(frozen=True, eq=False)
class FinishedRun:
    """What :func:`load_run` reads.

    Attributes
    ----------
    path : Path
    summary : dict
        ``summary.json``.
    config : dereps.learn.LearnConfig
        The run's configuration (with the backend :func:`load_run` was asked for).
    skill : dereps.skill.Skill
    mean : ndarray, shape (D,)
        Learned weight mean.
    cov : ndarray, shape (D, D)
        Search covariance at the end of the run.
    """

    path: Path
    summary: dict[str, Any]
    config: Any
    skill: Any
    mean: NDArray[np.float64]
    cov: NDArray[np.float64]


def load_run(run_dir: str | Path, backend: str | None = None) -> FinishedRun:
    """Read a run directory written by :func:`dereps.learn.learn`.

    Every file goes through the checked loader (:mod:`dereps.readers`:
    regular files only, size caps, no pickle, array shapes checked from
    their headers before allocation).  The task and the demonstrations are
    checked against the SHA-256 digests ``summary.json`` records
    (``task_sha256``, ``demos_sha256``; a run written before they were
    recorded: those of its checkpoint): an edited or replaced task file, or
    other demonstrations, are refused, never silently used.  A task file is
    read at the absolute path the run recorded (``task_file``), so the run
    reads the same from any working directory.

    Parameters
    ----------
    run_dir : path
    backend : str, optional
        Backend of the re-created skill (default: the run's).

    Raises
    ------
    CheckpointError
        Not a finished run directory (no or unreadable ``summary.json``,
        ``policy.npz``), or its task file or demonstrations differ from
        those the run learned from (one line naming the file).
    ConfigError
        The policy does not fit the run's ProMP.
    """
    from dereps.demos.io import load_demonstrations
    from dereps.learn import LearnConfig, build_skill, demos_digest
    from dereps.readers import load_npz, read_json

    run = Path(run_dir)
    if not (run / "summary.json").exists() and not (run / "summary.json").is_symlink():
        raise CheckpointError(f"{run} is not a finished run directory (it has no summary.json)")
    summary = read_json(run / "summary.json", error=CheckpointError, what="run summary",
                        max_bytes=_MAX_SUMMARY_BYTES)
    if not isinstance(summary, dict) or not isinstance(summary.get("config"), dict):
        got = type(summary.get("config") if isinstance(summary, dict) else summary).__name__
        raise CheckpointError(f"{run}/summary.json was not written by dereps learn (its "
                              f"{'config' if isinstance(summary, dict) else 'content'} is a "
                              f"JSON {got}, not an object)")
    missing = [k for k in ("task", "backend", "n_basis") if k not in summary["config"]]
    if missing:  # the defaults would silently re-create another run
        raise CheckpointError(f"{run}/summary.json: its config lacks {', '.join(missing)}")
    cfg = LearnConfig.from_json(summary["config"])
    if backend is not None:
        cfg = dataclasses.replace(cfg, backend=backend)
    task_sha, demos_sha = _recorded_digests(run, summary)
    cfg = _checked_task(run, summary, cfg, task_sha)
    if not (run / "policy.npz").exists() and not (run / "policy.npz").is_symlink():
        raise CheckpointError(f"{run} is not a finished run directory (it has no policy.npz)")
    demos = load_demonstrations(run / "demos.npz")
    if demos_sha is not None and demos_digest(demos) != demos_sha:
        raise CheckpointError(f"{run}/demos.npz: the demonstrations differ from those the run "
                              "learned from (their SHA-256 is not summary.json's demos_sha256); "
                              "restore them or learn again")
    skill, _, _, _ = build_skill(cfg, demos)
    D = skill.promp.dim
    arrays = load_npz(run / "policy.npz", error=CheckpointError, what="policy",
                      shapes={"mean": (None,), "cov": (None, None)}, required=("mean", "cov"))
    mean = np.array(arrays["mean"], dtype=float)
    cov = np.array(arrays["cov"], dtype=float)
    if mean.shape != (D,) or cov.shape != (D, D):
        raise ConfigError(f"policy.npz holds a mean {mean.shape} and covariance {cov.shape}; "
                          f"the run's ProMP needs ({D},) and ({D}, {D})")
    return FinishedRun(run, summary, cfg, skill, mean, cov)


#: Largest ``summary.json`` read (a few kB; its history is in ``history.csv``).
_MAX_SUMMARY_BYTES = 16 * 2**20

_HEX64 = re.compile(r"[0-9a-f]{64}")


def _recorded_digests(run: Path, summary: dict[str, Any]) -> tuple[str | None, str | None]:
    """The task and demonstration digests the run recorded (summary, else its checkpoint)."""
    task_sha, demos_sha = summary.get("task_sha256"), summary.get("demos_sha256")
    for name, v in (("task_sha256", task_sha), ("demos_sha256", demos_sha)):
        if v is not None and not (isinstance(v, str) and _HEX64.fullmatch(v)):
            raise CheckpointError(f"{run}/summary.json: {name} must be a SHA-256 (64 hex digits), "
                                  f"got {str(v)[:80]!r}")
    if task_sha is None and demos_sha is None:  # written before summaries recorded them
        from dereps.checkpoint import load_checkpoint

        meta: dict[str, Any] = {}
        for name in ("checkpoint.npz", "checkpoint.prev.npz"):
            try:
                meta = load_checkpoint(run / name)[1]
                break
            except CheckpointError:
                continue
        task_sha = meta.get("task_sha256") if isinstance(meta.get("task_sha256"), str) else None
        demos_sha = meta.get("demos_sha256") if isinstance(meta.get("demos_sha256"), str) else None
        if task_sha is None and demos_sha is None:
            warnings.warn(f"{run}/summary.json records no digest of the task file and the "
                          "demonstrations (written by an older dereps, without a checkpoint): "
                          "they are not checked", DerepsWarning, stacklevel=3)
    return task_sha, demos_sha


def _checked_task(run: Path, summary: dict[str, Any], cfg: Any, task_sha: str | None) -> Any:
    """``cfg`` with the task the run learned (its recorded file), checked against its digest."""
    from dereps.tasks.spec import task_digest

    recorded = summary.get("task_file")
    if recorded is not None and not (isinstance(recorded, str) and recorded):
        raise CheckpointError(f"{run}/summary.json: task_file must be a path, got {recorded!r}")
    task = recorded if recorded is not None else cfg.task
    if recorded is not None and not Path(recorded).exists():
        raise CheckpointError(f"{run}: the run's task file {recorded} does not exist (moved or "
                              "deleted); restore it to read the run")
    if task_sha is not None:
        try:
            now = task_digest(task)
        except DerepsError as exc:
            raise CheckpointError(f"{run}: the run's task {task!r} cannot be read ({exc})") from None
        if now != task_sha:
            if recorded is not None or Path(task).suffix == ".toml" or Path(task).exists():
                raise CheckpointError(f"{run}: the task file {task} differs from the one the run "
                                      "learned (its SHA-256 is not summary.json's task_sha256); "
                                      "restore the file the run learned or learn again")
            raise CheckpointError(f"{run}: the built-in task {task!r} of this dereps differs from "
                                  "the one the run learned (its SHA-256 is not summary.json's "
                                  "task_sha256); read the run with the dereps that wrote it")
    return cfg if task == cfg.task else dataclasses.replace(cfg, task=task)
