"""The learning loop: demonstrations -> ProMP -> demonstration-enhanced REPS.

:func:`learn` runs Algorithm 1 of the paper on a task and a backend, writes
a checkpoint after every update (atomically, with the RNG state), and
resumes a killed run to bitwise the same result.

Outputs in the run directory:

``summary.json``   what the run achieved (see :class:`LearnResult`)
``history.csv``    one row per update (update 0 = the initial policy)
``policy.npz``     weights mean and covariance with the ProMP layout
``trajectory.npz`` the reproduced (commanded) and executed mean trajectory
``demos.npz``      the demonstrations used
``checkpoint.npz`` everything needed to resume
``figures/``       reward, metric and trajectory figures; rendered PNGs

The package in pieces, one module per concept:

:mod:`~dereps.learn.config`    the run configuration and the method table
:mod:`~dereps.learn.build`     task checks, demonstrations, ProMP, skill and prior
:mod:`~dereps.learn.evaluate`  sample evaluation with every failure one clear error
:mod:`~dereps.learn.rundir`    the run directory: checks, clearing, output files
:mod:`~dereps.learn.resume`    checkpoint metadata checked against the run
:mod:`~dereps.learn.result`    the record of ``summary.json``, the history columns
:mod:`~dereps.learn.loop`      :func:`learn`: the loop, checkpoints and resume
"""

from __future__ import annotations

from dereps.learn.build import (
    MIN_DEMO_STEPS,
    build_skill,
    check_reachable,
    check_timing,
    demos_digest,
)
from dereps.learn.config import METHODS, OPTIMIZERS, SWITCHES, LearnConfig, config_for_method
from dereps.learn.evaluate import RewardEvaluationError
from dereps.learn.loop import learn
from dereps.learn.result import HISTORY_BASE, LearnResult, history_fields
from dereps.learn.rundir import OUTPUT_FILES

__all__ = [
    "LearnConfig",
    "LearnResult",
    "learn",
    "METHODS",
    "config_for_method",
    "build_skill",
    "RewardEvaluationError",
    "OUTPUT_FILES",
    "check_reachable",
    "check_timing",
    "SWITCHES",
    "demos_digest",
    "HISTORY_BASE",
    "MIN_DEMO_STEPS",
    "OPTIMIZERS",
    "history_fields",
]
