"""A finished run directory read back: its configuration, policy and skill.

``dereps render`` and ``dereps export`` re-create the skill of a run from
its files alone: the configuration in ``summary.json`` (task and options),
the policy in ``policy.npz`` (weight mean and covariance) and the
demonstrations in ``demos.npz`` (they define the ProMP's layout and, for
the LfD-only baseline, the conditioned prior).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dereps.errors import CheckpointError, ConfigError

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

    Parameters
    ----------
    run_dir : path
    backend : str, optional
        Backend of the re-created skill (default: the run's).

    Raises
    ------
    CheckpointError
        Not a finished run directory (no or unreadable ``summary.json``,
        ``policy.npz``).
    ConfigError
        The policy does not fit the run's ProMP.
    """
    from dereps.demos.io import load_demonstrations
    from dereps.learn import LearnConfig, build_skill

    run = Path(run_dir)
    try:
        summary = json.loads((run / "summary.json").read_text(encoding="utf-8"))
        with np.load(run / "policy.npz", allow_pickle=False) as z:
            mean = np.array(z["mean"], dtype=float)
            cov = np.array(z["cov"], dtype=float)
    except (OSError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{run} is not a finished run directory ({exc})") from None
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
    demos = load_demonstrations(run / "demos.npz")
    skill, _, _, _ = build_skill(cfg, demos)
    D = skill.promp.dim
    if mean.shape != (D,) or cov.shape != (D, D):
        raise ConfigError(f"policy.npz holds a mean {mean.shape} and covariance {cov.shape}; "
                          f"the run's ProMP needs ({D},) and ({D}, {D})")
    return FinishedRun(run, summary, cfg, skill, mean, cov)
