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
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import signal
import sys
import threading
import time as _time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from dereps import history
from dereps.atomic import (
    atomic_write_bytes,
    atomic_write_text,
    fsync_dir,
    npz_bytes,
    remove_temporaries,
)
from dereps.checkpoint import load_checkpoint, previous_path, save_checkpoint
from dereps.demos.demonstration import Demonstration
from dereps.errors import (
    BackendError,
    CheckpointError,
    ConfigError,
    DemonstrationError,
    DerepsWarning,
    NonFiniteRewardError,
    OutputDirError,
    TaskFileError,
    UnknownNameError,
)
from dereps.limits import check_counts, check_learning
from dereps.lock import directory_lock
from dereps.promp import GaussianBasis, ProMP
from dereps.search import REPS, BufferConfig, ExpandedSearch, Gaussian, Optimizer, REPSConfig
from dereps.skill import Skill, broad_prior, shape_metrics, synthesize_demos
from dereps.tasks.reward import Evaluation, check_thresholds, metric_names
from dereps.tasks.spec import TaskSpec, load_task, task_digest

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
]


class RewardEvaluationError(BackendError):
    """Executing or scoring samples raised; the update was not applied.

    The message names the update and, where it can be found by evaluating
    the samples one by one, the index of the sample that raised.
    """


#: Fewest samples of a demonstration the ProMP is fitted to (two samples give a
#: degenerate fit whose quaternions vanish; a motion's shape needs more).
MIN_DEMO_STEPS = 10

#: Files of a run directory (``figures/`` holds the figures).
OUTPUT_FILES = ("summary.json", "history.csv", "policy.npz", "trajectory.npz", "demos.npz",
                "checkpoint.npz", "checkpoint.prev.npz")

#: Optimisers of the weight vector (``"condition"``: none, learning from demonstration only).
OPTIMIZERS = ("reps", "cmaes", "prompt", "condition")

#: Methods by name: (optimizer, revisit, expand, buffer, lfd).
METHODS: dict[str, tuple[str, bool, bool, bool, bool]] = {
    "dereps": ("reps", True, True, True, True),
    "reps": ("reps", False, False, False, True),
    "reps+revisit": ("reps", True, False, False, True),
    "reps+expand": ("reps", False, True, False, True),
    "reps+buffer": ("reps", False, False, True, True),
    "dereps-nolfd": ("reps", True, True, True, False),
    "reps-nolfd": ("reps", False, False, False, False),
    "cmaes": ("cmaes", False, False, False, True),
    "prompt": ("prompt", False, False, False, True),
    "reps+revisit+buffer": ("reps", True, False, True, True),
    "promp-condition": ("condition", False, False, False, True),
}

#: The keys of :data:`METHODS`' tuples after the optimiser: the mechanism switches.
SWITCHES = ("revisit", "expand", "buffer", "lfd")


@dataclass(frozen=True)
class LearnConfig:
    """Everything that determines a learning run (same config + seed -> same numbers).

    Parameters
    ----------
    task : str
        Built-in task name or path of a TOML task file.
    backend : str
        ``"mujoco"`` or ``"kinematic"``.
    optimizer : str
        ``"reps"`` (the paper's method, with the mechanisms below),
        ``"cmaes"`` or ``"prompt"`` (baselines; the mechanisms must be off),
        or ``"condition"``: learning from demonstration only, the
        demonstrations' ProMP conditioned on the task's targets
        (:func:`dereps.skill.condition_on_task`), executed once and never
        updated (``max_updates`` does not apply; ``lfd`` must be on).
    seed : int
        Seeds every random draw of the run (demonstrator and search).
    max_updates : int
        At most this many policy updates (paper: 300), >= 1.
    rollouts : int
        ``K`` samples per update (paper: 100), >= 2.
    kl_bound : float
        ``epsilon`` (paper: 0.5), in ``(0, log K)``.
    revisit, expand, buffer : bool
        The three search mechanisms (Eqs. 30-32).
    lfd : bool
        Initialise from the demonstrations' ProMP (True) or from a broad
        Gaussian around the rig's initial pose (False, Fig. 6).
    n_basis : int
        Basis functions per DoF (paper: 30).
    demos : str or None
        Demonstration file (npz, csv directory, hdf5); None: the task's
        synthetic demonstrator.
    n_demos : int or None
        Synthetic demonstrations (default: the task's, paper: 30).
    stop_at_threshold : bool
        Stop at the first update whose mean meets the task's thresholds
        (the paper's termination condition).
    expansion_factor, expansion_threshold, expansion_window : float, float, int
        Expanded search (Eq. 31).
    buffer_mix, buffer_capacity, buffer_decay : float, int, float
        Experience buffer (Eq. 32); ``beta`` of update ``l`` is
        ``buffer_mix * buffer_decay**l`` (see :class:`~dereps.search.BufferConfig`).
    revisit_mode : {"mean", "policy"}
        What a rejected update reverts (see :class:`~dereps.search.REPSConfig`).
    cov_floor : float
        Covariance floor relative to the prior's diagonal.
    threads : int or None
        Physics threads of the MuJoCo backend (None: all cores).  Does not
        change any number, only the speed.
    """

    task: str = "assembly"
    backend: str = "mujoco"
    optimizer: str = "reps"
    seed: int = 0
    max_updates: int = 300
    rollouts: int = 100
    kl_bound: float = 0.5
    revisit: bool = True
    expand: bool = True
    buffer: bool = True
    lfd: bool = True
    n_basis: int = 30
    demos: str | None = None
    n_demos: int | None = None
    stop_at_threshold: bool = True
    expansion_factor: float = 1.3
    expansion_threshold: float = 0.25
    expansion_window: int = 3
    buffer_mix: float = 0.2
    buffer_capacity: int = 30
    buffer_decay: float = 0.9
    revisit_mode: str = "mean"
    cov_floor: float = 1e-4
    threads: int | None = None

    def __post_init__(self) -> None:
        from dereps.sim.backend import BACKENDS

        for name in ("seed", "max_updates", "rollouts", "n_basis", "n_demos", "threads",
                     "expansion_window", "buffer_capacity"):
            v = getattr(self, name)
            if v is None and name in ("n_demos", "threads"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ConfigError(f"{name} must be an integer, got {v!r}")
        for name in ("kl_bound", "expansion_factor", "expansion_threshold", "buffer_mix",
                     "buffer_decay", "cov_floor"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ConfigError(f"{name} must be a number, got {v!r}")
        for name in ("revisit", "expand", "buffer", "lfd", "stop_at_threshold"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ConfigError(f"{name} must be true or false, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        for name in ("backend", "optimizer", "revisit_mode", "demos"):
            v = getattr(self, name)
            if not isinstance(v, str) and not (name == "demos" and v is None):
                raise ConfigError(f"{name} must be a string, got {v!r}")
        if not isinstance(self.task, str) or not self.task:
            raise ConfigError(f"task must be a task name or a TOML path, got {self.task!r}")
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed}")
        if self.threads is not None and self.threads < 1:
            raise ConfigError(f"threads must be >= 1, got {self.threads}")
        for name in ("seed", "max_updates", "rollouts", "n_basis", "n_demos", "threads",
                     "expansion_window", "buffer_capacity"):  # numpy scalars -> JSON-able
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, int(v))
        for name in ("kl_bound", "expansion_factor", "expansion_threshold", "buffer_mix",
                     "buffer_decay", "cov_floor"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if self.backend not in BACKENDS:
            raise UnknownNameError("backend", self.backend, BACKENDS)
        if self.optimizer not in OPTIMIZERS:
            raise UnknownNameError("optimizer", self.optimizer, OPTIMIZERS)
        if self.optimizer != "reps" and (self.revisit or self.expand or self.buffer):
            raise ConfigError(
                f"the search mechanisms belong to REPS; turn them off for optimizer {self.optimizer!r}"
            )
        if self.optimizer == "condition" and not self.lfd:
            raise ConfigError("optimizer 'condition' conditions the demonstrations' ProMP; "
                              "it needs lfd on")
        if self.max_updates < 1:
            raise ConfigError(f"max_updates must be an integer >= 1, got {self.max_updates}")
        if self.rollouts < 2:
            raise ConfigError(f"rollouts (K) must be an integer >= 2, got {self.rollouts}")
        if self.n_basis < 2:
            raise ConfigError(f"n_basis (basis functions per DoF) must be an integer >= 2, got {self.n_basis}")
        if self.n_demos is not None and self.n_demos < 2:
            raise ConfigError(f"n_demos must be >= 2, got {self.n_demos}")
        check_counts(rollouts=self.rollouts, n_basis=self.n_basis, n_demos=self.n_demos)
        self.reps_config()  # validates K, epsilon and the mechanism parameters

    def reps_config(self, reward_reference: float = 0.0) -> REPSConfig:
        """The :class:`REPSConfig` of this run.

        ``reward_reference`` is the task's best possible reward
        (:attr:`TaskSpec.reward_supremum`), the reference of expanded
        search's stall test.
        """
        return REPSConfig(
            kl_bound=self.kl_bound,
            n_rollouts=self.rollouts,
            cov_floor=self.cov_floor,
            revisit=self.revisit,
            revisit_mode=self.revisit_mode,
            expand=ExpandedSearch(self.expansion_factor, self.expansion_threshold,
                                  self.expansion_window, reward_reference) if self.expand else None,
            buffer=BufferConfig(self.buffer_mix, self.buffer_capacity, decay=self.buffer_decay) if self.buffer else None,
        )

    def make_optimizer(self, prior: Gaussian, demo_weights: np.ndarray | None,
                       reward_reference: float = 0.0) -> Optimizer:
        """The optimiser of this run, started at ``prior`` (``reward_reference``: see :meth:`reps_config`)."""
        if self.optimizer == "cmaes":
            from dereps.search.cmaes import CMAES, CMAESConfig

            return CMAES(prior, CMAESConfig(n_rollouts=self.rollouts))
        if self.optimizer == "prompt":
            from dereps.search.prompt import PROMPT, PROMPTConfig

            return PROMPT(prior, PROMPTConfig(n_rollouts=self.rollouts))
        # "condition" holds its distribution in a REPS that is never updated
        return REPS(prior, self.reps_config(reward_reference),
                    demo_weights=demo_weights if self.lfd else None)

    @property
    def method(self) -> str:
        """Name of the method (see :data:`METHODS`), or ``"custom"``."""
        key = (self.optimizer, self.revisit, self.expand, self.buffer, self.lfd)
        for name, v in METHODS.items():
            if v == key:
                return name
        return "custom"

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def for_task(cls, task: str = "assembly", method: str | None = None, **overrides: Any) -> LearnConfig:
        """The config of a run on ``task`` with the task's own learner defaults.

        A task file's ``[learn]`` table (:data:`dereps.tasks.spec.LEARN_KEYS`)
        says how that task is learned (``method``, ``kl_bound``,
        ``max_updates``, mechanism switches, ...).  Precedence, highest first:
        ``overrides`` that are not None (the command line), the mechanism
        switches of ``method`` (an explicit method replaces the task's choice
        of mechanisms, not its other defaults), the task's ``[learn]``, the
        field defaults of this class.

        Raises
        ------
        UnknownNameError
            ``method`` (or the task's ``learn.method``) is not in :data:`METHODS`.
        TaskFileError
            A ``[learn]`` value is out of range (the message names the key).
        """
        spec = load_task(task)
        table = dict(spec.learn)
        task_method = table.pop("method", None)

        def switches(name: str) -> dict[str, Any]:
            if name not in METHODS:
                raise UnknownNameError("method", name, METHODS)
            optimizer, *mech = METHODS[name]
            return {"optimizer": optimizer, **dict(zip(SWITCHES, mech, strict=True))}

        values: dict[str, Any] = {}
        if method is None:
            if task_method is not None:
                values.update(switches(task_method))
            values.update(table)
        else:
            values.update({k: v for k, v in table.items() if k not in SWITCHES})
            values.update(switches(method))
        try:
            cls(task=task, **values)
        except ConfigError as exc:
            raise TaskFileError(f"{task}: [learn]: {exc}") from None
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(task=task, **values)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LearnConfig:
        """The config :meth:`to_json` wrote (a run's ``summary.json`` or checkpoint meta).

        Keys that are not fields (written by another version) are ignored;
        the values are validated as in the constructor.
        """
        if not isinstance(data, Mapping):
            raise ConfigError(f"a run's config must be a table of options, got {type(data).__name__}")
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


def config_for_method(method: str, **overrides: Any) -> LearnConfig:
    """A :class:`LearnConfig` for a REPS variant of :data:`METHODS`."""
    if method not in METHODS:
        raise UnknownNameError("method", method, METHODS)
    optimizer, revisit, expand, buffer, lfd = METHODS[method]
    return LearnConfig(optimizer=optimizer, revisit=revisit, expand=expand, buffer=buffer,
                       lfd=lfd, **overrides)


@dataclass(frozen=True)
class LearnResult:
    """What a run achieved (the content of ``summary.json``).

    Attributes
    ----------
    task, backend, method : str
    seed : int
    updates : int
        Updates performed.
    rollouts : int
        Rollouts performed in all (``K`` per update plus one per mean test).
    success : bool
        Whether the final mean meets every threshold.
    updates_to_threshold : int or None
        First update whose mean met the thresholds (0: the initial policy).
    metrics : dict
        Task metrics of the final mean (SI, names end in ``_m``/``_rad``).
    reward : float
        Reward of the final mean.
    wall_s : float
        Wall time of the run, s (summed over resumed segments).
    max_kl : float
        Largest realised sample KL of any update (0 for optimisers without one).
    warnings : tuple of str
        What the run warned about (joints too fast for the robot, ...).
    shape : dict
        Shape preservation of the final mean (:func:`shape_metrics`).
    out_dir : str or None
    history_header, history
        The rows of ``history.csv`` (not part of ``summary.json``).
    trajectory : ndarray, shape (G, A, 3), or None
        Commanded TCP positions of the final mean, m.
    initial_trajectory : ndarray, shape (G, A, 3), or None
        Commanded TCP positions of the initial mean (the LfD reproduction), m.
    """

    task: str
    backend: str
    method: str
    seed: int
    updates: int
    rollouts: int
    success: bool
    updates_to_threshold: int | None
    metrics: dict[str, float]
    reward: float
    wall_s: float
    max_kl: float
    shape: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    out_dir: str | None = field(default=None, compare=False)
    history_header: tuple[str, ...] = field(default=(), compare=False, repr=False)
    history: tuple[tuple[float, ...], ...] = field(default=(), compare=False, repr=False)
    trajectory: Any = field(default=None, compare=False, repr=False)
    initial_trajectory: Any = field(default=None, compare=False, repr=False)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("out_dir", "history_header", "history", "trajectory", "initial_trajectory"):
            d.pop(k)
        return d


HISTORY_BASE = history.base_columns(history.SEARCH_COLUMNS)


def build_skill(
    config: LearnConfig,
    demos: Sequence[Demonstration] | None = None,
    task: TaskSpec | None = None,
) -> tuple[Skill, ProMP, tuple[Demonstration, ...], Gaussian]:
    """Task, backend, demonstrations, ProMP and prior of a run (deterministic in the seed).

    Returns
    -------
    skill : Skill
    demo_promp : ProMP
        The ProMP fitted to the demonstrations (the LfD prior and the
        reference of the shape metrics).
    demos : tuple of Demonstration
    prior : Gaussian
        The initial search distribution (LfD prior, or the broad prior).
    """
    from dereps.demos.io import load_demonstrations
    from dereps.sim.backend import make_backend

    task = task or load_task(config.task)
    check_learning(rollouts=config.rollouts, n_basis=config.n_basis, n_arms=task.n_arms,
                   n_steps=task.n_steps)
    check_thresholds(task)
    rig = task.rig.build()
    check_timing(task)
    check_reachable(task, rig)
    options = {"nthread": config.threads} if config.backend == "mujoco" and config.threads else {}
    backend = make_backend(config.backend, rig, task.scene, **options)
    root = np.random.default_rng(config.seed)
    demo_rng = np.random.default_rng(root.integers(2**63))
    source = f"{config.demos}: " if demos is None and config.demos else ""
    if demos is None:
        demos = load_demonstrations(config.demos) if config.demos else synthesize_demos(
            task, demo_rng, config.n_demos)
    from dereps.demos.timing import apply_timing

    demos = apply_timing(tuple(demos), task.timing.timing, task.timing.idle_speed,
                         task.timing.max_duration_ratio)
    if len(demos) < 2:
        raise DemonstrationError(f"at least 2 demonstrations are needed, got {len(demos)}")
    short = [i for i, d in enumerate(demos) if d.n_steps < MIN_DEMO_STEPS]
    if short:
        shown = ", ".join(f"{i} ({demos[i].n_steps})" for i in short[:10])
        more = "" if len(short) <= 10 else f" (+{len(short) - 10} more)"
        raise DemonstrationError(
            f"{source}demonstration(s) {shown}{more} have fewer than {MIN_DEMO_STEPS} samples (in "
            "parentheses); a ProMP fit needs samples spread over the motion: record them finer"
        )
    if demos[0].n_arms != rig.n_arms:
        raise DemonstrationError(
            f"demonstrations have {demos[0].n_arms} arms, task {task.name!r} has {rig.n_arms}"
        )
    promp = ProMP.fit_poses(demos, basis=GaussianBasis(config.n_basis))
    if config.optimizer == "condition":
        from dereps.skill import condition_on_task

        prior_promp = condition_on_task(promp, task)
    elif config.lfd:
        prior_promp = promp
    else:
        p0, q0 = rig.initial_tcp()
        prior_promp = broad_prior(task, p0, q0, n_basis=config.n_basis)
    return Skill(task, prior_promp, backend), promp, demos, Gaussian(prior_promp.mean, prior_promp.cov)


def check_timing(task: TaskSpec) -> None:
    """Refuse a docking target at or before its arm's grasp (``t2 <= t1``).

    Raises
    ------
    TaskFileError
        Naming the target, its time and the grasp time.
    """
    grasp_t = {g.arm: g.time for g in task.scene.grasps}
    for i, tp in enumerate(task.targets):
        t1 = grasp_t.get(tp.arm)
        if tp.label == "dock" and t1 is not None and not tp.time > t1:
            raise TaskFileError(
                f"task {task.name!r}: targets[{i}] (dock, arm {tp.arm}) at t2 = {tp.time:g} s must "
                f"come after arm {tp.arm}'s grasp at t1 = {t1:g} s"
            )


def check_reachable(task: TaskSpec, rig: Any) -> None:
    """Refuse a task asking for TCP positions or demonstrator key poses some arm cannot reach.

    Every target, grasp point and grasp goal must be within the arm's reach
    (:func:`dereps.tasks.reach.check_task_reach`).  Each key pose of each
    arm of the demonstrator (if the task has one) is solved by IK on its own
    (from the arm's initial posture); a pose the IK cannot meet within its
    tolerance is reported with the arm, the key and the residual.

    Raises
    ------
    TaskFileError
        Naming every unreachable point or (key, arm) pair.
    """
    from dereps.tasks.reach import check_task_reach

    check_task_reach(task, rig)
    if task.demonstrator is None:
        return
    keys = task.demonstrator.keys
    pos = np.array([k.pos for k in keys], dtype=float)[:, None]  # (keys, 1, A, 3)
    quat = np.array([k.quat for k in keys], dtype=float)[:, None]
    res = rig.ik_trajectory(pos, quat)
    if bool(np.all(res.ok)):
        return
    perr, rerr = res.pos_error[:, 0], res.rot_error[:, 0]  # (keys, A)
    bad = []
    for a in range(perr.shape[1]):
        for i in np.flatnonzero(~np.isfinite(perr[:, a]) | (perr[:, a] > _REACH_TOL_M)
                                | ~np.isfinite(rerr[:, a]) | (rerr[:, a] > _REACH_TOL_RAD)):
            bad.append(f"arm {a} at demonstrator.keys[{i}] (t = {keys[i].time:g} s, "
                       f"pos {np.round(keys[i].pos[a], 3).tolist()} m): IK residual "
                       f"{perr[i, a]:.3g} m, {rerr[i, a]:.3g} rad")
    if bad:
        raise TaskFileError(f"task {task.name!r}: key pose(s) out of reach: {'; '.join(bad)}")


#: IK residuals above which a key pose counts as unreachable (loose: IK meets 1e-5).
_REACH_TOL_M = 1e-3
_REACH_TOL_RAD = 1e-2


def _history_header(task: TaskSpec) -> list[str]:
    return history.header(history.SEARCH_COLUMNS, metric_names(task))


def _csv_text(header: Sequence[str], rows: Sequence[Sequence[float]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([repr(float(x)) for x in r])
    return buf.getvalue()


def _visible(out: Path) -> list[Path]:
    """Entries of ``out`` other than dot files (locks, temporary files)."""
    return [p for p in out.iterdir() if not p.name.startswith(".")]


def _check_out_dir(out: Path, resume: bool, force: bool) -> None:
    """Refuse an output directory that holds another run (read only: writes nothing)."""
    if resume and force:
        raise ConfigError("--resume continues the run in the output directory and --force "
                          "overwrites it; pass one of them")
    if out.exists() and not out.is_dir():
        raise OutputDirError(f"output directory {out} exists and is not a directory")
    figdir = out / "figures"
    if figdir.is_symlink() or (figdir.exists() and not figdir.is_dir()):
        raise OutputDirError(
            f"{figdir} is {'a symbolic link' if figdir.is_symlink() else 'not a directory'}; "
            "dereps writes its figures there and does not follow links out of the output "
            "directory (remove it or choose another --out)"
        )
    ckpt = out / "checkpoint.npz"
    if resume:
        if not ckpt.is_file() and not previous_path(ckpt).is_file():
            raise CheckpointError(
                f"cannot resume: {out} holds no checkpoint (checkpoint.npz); "
                "start the run without --resume"
            )
        return
    if out.is_dir() and _visible(out) and not force:
        raise OutputDirError(
            f"output directory {out} already holds files (another run?); "
            "pass --resume to continue it or --force to overwrite it"
        )


def _clear_run(out: Path) -> None:
    """Delete the files of a previous run in ``out``: only the names dereps writes.

    The user's own files (in ``out`` or ``out/figures``) are kept, and a
    ``figures`` link is never followed (:func:`_check_out_dir` refuses one).
    """
    from dereps.plots import is_figure_name

    for name in OUTPUT_FILES:
        (out / name).unlink(missing_ok=True)
    figdir = out / "figures"
    if figdir.is_dir() and not figdir.is_symlink():
        for f in figdir.iterdir():
            if is_figure_name(f.name) and (f.is_symlink() or not f.is_dir()):
                f.unlink(missing_ok=True)
        _remove_stale_temporaries(out)
        with contextlib.suppress(OSError):
            figdir.rmdir()  # only if empty: never delete a user's files


def _remove_stale_temporaries(out: Path) -> None:
    """Temporaries of dereps' own files left by a process killed in an atomic write."""
    from dereps.plots import is_figure_name

    remove_temporaries(out, OUTPUT_FILES.__contains__)
    remove_temporaries(out / "figures", is_figure_name)


@contextlib.contextmanager
def _interrupts_deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM while a checkpoint is written; delivered right after.

    The files are atomic anyway; this keeps ``checkpoint.npz`` and
    ``history.csv`` of the same update together when Ctrl-C arrives.
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def demos_digest(demos: Sequence[Demonstration]) -> str:
    """SHA-256 (hex) of demonstrations' arrays: the same for the same data in any file format."""
    h = hashlib.sha256()
    for d in demos:
        for a in (d.time, d.poses):
            a = np.ascontiguousarray(a, dtype=float)
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
    return h.hexdigest()


def _first_raising_sample(skill: Skill, W: np.ndarray) -> tuple[int, BaseException] | None:
    """Evaluate samples one by one; the first that raises, or None."""
    if W.shape[0] < 2:
        return None
    for i in range(W.shape[0]):
        try:
            skill.evaluate(W[i:i + 1])
        except Exception as exc:  # noqa: BLE001 - any failure of user/backend code
            return i, exc
    return None


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class _Evaluator:
    """``skill.evaluate`` that turns any failure into one clear DerepsError.

    A sample evaluation that raises, returns the wrong number of rewards or a
    NaN/inf reward stops the run *before* the update is applied; the message
    names the update, the sample index and what the checkpoint holds.
    """

    def __init__(self, skill: Skill, checkpointed: bool) -> None:
        self.skill = skill
        self.checkpointed = checkpointed

    def _tail(self, update: int, intact: int) -> str:
        if intact < 0:
            return "the run was not started" + ("; nothing was written" if self.checkpointed else "")
        applied = "the update was not applied; " if intact < update else ""
        if self.checkpointed:
            return (f"{applied}the checkpoint of update {intact} is intact "
                    "(fix the cause, then resume with --resume)")
        return applied.rstrip("; ") or "the run stopped"

    def __call__(self, W: np.ndarray, update: int, mean: bool, intact: int | None = None) -> Evaluation:
        """Evaluate ``W`` for update ``update``; ``intact``: the last update checkpointed."""
        intact = update - 1 if intact is None else intact
        what = "the mean policy" if mean else "a sample"
        where = f"update {update}" + (" (the initial policy)" if update == 0 else "")
        K = W.shape[0]
        try:
            ev, _ = self.skill.evaluate(W)
        except Exception as exc:  # noqa: BLE001 - backend or reward code of any kind
            found = None if mean else _first_raising_sample(self.skill, W)
            if found is not None:
                i, exc1 = found
                msg = f"{where}: evaluating sample {i} of {K} raised {_describe(exc1)}"
            elif mean:
                msg = f"{where}: evaluating the mean policy raised {_describe(exc)}"
            else:
                msg = (f"{where}: evaluating the {K} samples raised {_describe(exc)} "
                       "(no single sample raises on its own)")
            raise RewardEvaluationError(f"{msg}; {self._tail(update, intact)}") from exc
        r = np.asarray(ev.rewards)
        if r.shape != (K,) or r.dtype.kind not in "fiu":
            raise RewardEvaluationError(
                f"{where}: the reward of {what} has shape {r.shape} and dtype {r.dtype}, "
                f"expected ({K},) numbers; {self._tail(update, intact)}"
            )
        bad = np.flatnonzero(~np.isfinite(r))
        if bad.size:
            values = ", ".join(sorted({repr(float(r[i])) for i in bad}))
            if mean:
                msg = f"{where}: the reward of the mean policy is not finite ({values})"
            else:
                shown = ", ".join(str(i) for i in bad[:10])
                more = "" if bad.size <= 10 else f" (+{bad.size - 10} more)"
                msg = f"{where}: non-finite reward ({values}) for sample(s) {shown}{more} of {K}"
            raise NonFiniteRewardError(bad, f"{msg}; {self._tail(update, intact)}")
        return ev


def learn(
    config: LearnConfig,
    out_dir: str | Path | None = None,
    *,
    resume: bool = False,
    force: bool = False,
    progress: bool | str | Callable[[int, dict[str, float]], None] = False,
    demos: Sequence[Demonstration] | None = None,
    figures: bool = True,
) -> LearnResult:
    """Learn a skill: ProMP from demonstrations, then REPS (Algorithm 1).

    Parameters
    ----------
    config : LearnConfig
    out_dir : path, optional
        Run directory; None runs in memory (no checkpoint, no files).
    resume : bool
        Continue the run in ``out_dir`` from its checkpoint.  The result is
        bitwise the same as an uninterrupted run with the same config
        (``policy.npz``, ``history.csv`` and ``trajectory.npz`` byte for
        byte).  Only ``max_updates`` (and ``threads``) may differ from the
        checkpoint's config: a finished run resumed with a larger budget
        continues to it, the same as a run started with that budget (its
        ``summary.json`` is removed until the new end).  The task file and
        the demonstrations are compared by content (SHA-256), not by path:
        an edited task file is refused.  A corrupted ``checkpoint.npz`` is
        reported and the previous one (``checkpoint.prev.npz``) used, with a
        warning on stderr; every metadata field is type- and range-checked.
    force : bool
        Overwrite a previous run in ``out_dir`` (only the files dereps writes
        are deleted, figures included, and only once the new run has been
        validated; a ``figures`` link is refused).
    progress : bool, "plain" or callable
        True shows a rich progress bar (for a terminal); ``"plain"`` writes
        one line per update to stderr (at most one every 2 s, for logs:
        :class:`dereps.progress.PlainProgress`); a callable gets ``(update, row)``.
    demos : sequence of Demonstration, optional
        Demonstrations to use instead of ``config.demos``/the demonstrator.
    figures : bool
        Write figures (and MuJoCo renders) at the end.

    Every input (configuration, task, demonstrations, output directory,
    checkpoint) is validated before anything is written.  A sample whose
    evaluation raises or gives a NaN/inf reward stops the run before the
    update is applied, with the checkpoint of the previous update intact.

    Raises
    ------
    OutputDirError, CheckpointError, ConfigError, TaskFileError, DemonstrationError,
    NonFiniteRewardError, RewardEvaluationError
    """
    t_start = _time.perf_counter()
    out = Path(out_dir) if out_dir is not None else None
    if resume and out is None:
        raise ConfigError("resume needs an output directory")
    if out is not None:
        _check_out_dir(out, resume, force)
    with contextlib.ExitStack() as stack:
        # One BLAS thread: multithreaded BLAS reductions round differently on
        # machines with other core counts, and REPS amplifies a 1e-15
        # difference into another run (measured: 38 instead of 33 updates to
        # the threshold on the MuJoCo assembly).  Same seed, same numbers,
        # on any machine; MuJoCo's own threads are unaffected.
        from threadpoolctl import threadpool_limits

        stack.enter_context(threadpool_limits(limits=1, user_api="blas"))
        return _learn(config, out, resume=resume, force=force, progress=progress, demos=demos,
                      figures=figures, t_start=t_start, stack=stack)


def _load_resume_state(ckpt_path: Path, config: LearnConfig) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    try:
        state, meta = load_checkpoint(ckpt_path)
    except CheckpointError as exc:
        prev = previous_path(ckpt_path)
        if not prev.is_file():
            raise
        try:
            state, meta = load_checkpoint(prev)
        except CheckpointError as exc2:
            raise CheckpointError(f"{exc}; the previous checkpoint is bad too: {exc2}") from None
        sys.stderr.write(
            f"warning: {exc}; resuming from the previous checkpoint {prev.name} "
            f"(update {int(state.get('search.updates', -1))})\n"
        )
    _check_meta(meta, ckpt_path)
    # the budget may change: a run is a prefix of a longer one (nothing else depends on
    # it); the task and the demonstrations are compared by their content (SHA-256), so
    # the same files under another path (absolute or relative) are the same run
    free = {"threads", "max_updates"}
    free |= {"task"} if "task_sha256" in meta else set()
    free |= {"demos"} if "demos_sha256" in meta else set()
    saved = {k: v for k, v in meta["config"].items() if k not in free}
    now = {k: v for k, v in config.to_json().items() if k not in free}
    if saved != now:
        diff = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
        raise CheckpointError(
            f"the checkpoint was written with a different configuration ({', '.join(diff)}); "
            "resume with the same options"
        )
    if "history" not in state:
        raise CheckpointError(f"checkpoint {ckpt_path} lacks the history; it was not written by learn()")
    done = meta["updates"]
    if config.max_updates < done:
        raise CheckpointError(
            f"the checkpoint is at update {done}; resume with max_updates >= {done} "
            f"(got {config.max_updates})"
        )
    return state, meta


#: Type and range of every checkpoint meta field learn() writes (None: may be null).
_META_INTS = {"updates": False, "n_rollouts": False, "first_success": True}
_META_FLOATS = ("max_kl", "wall_s")
_META_STRINGS = {"rng": True, "demos_sha256": False, "task_sha256": False}  # required?
_INT_MAX = 2**63 - 1


def _check_meta(meta: Mapping[str, Any], path: Path) -> None:
    """Refuse checkpoint metadata with a missing field, a wrong type or an out-of-range value.

    The checksum proves only that the file is what some writer wrote; this
    makes sure it is what :func:`learn` writes, before any value is used.

    Raises
    ------
    CheckpointError
        Naming the field, its value and what it must be.
    """
    def bad(key: str, what: str) -> CheckpointError:
        shown = repr(meta.get(key))
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        return CheckpointError(f"checkpoint {path}: meta field {key!r} = {shown} must be {what}; "
                               "it was not written by learn()")

    for key in ("config", *_META_INTS, *_META_FLOATS, "rng"):
        if key not in meta:
            raise CheckpointError(f"checkpoint {path} lacks {key!r}; it was not written by learn()")
    if not isinstance(meta["config"], dict):
        raise bad("config", "a table of the run's options")
    for key, nullable in _META_INTS.items():
        v = meta[key]
        if v is None and nullable:
            continue
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= _INT_MAX:
            raise bad(key, f"an integer in [0, {_INT_MAX}]" + (" or null" if nullable else ""))
    if meta["first_success"] is not None and meta["first_success"] > meta["updates"]:
        raise bad("first_success", f"at most the update count ({meta['updates']}) or null")
    for key in _META_FLOATS:
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise bad(key, "a finite number >= 0")
    for key, required in _META_STRINGS.items():
        if (required or key in meta) and not isinstance(meta.get(key), str):
            raise bad(key, "a string")


def _learn(
    config: LearnConfig,
    out: Path | None,
    *,
    resume: bool,
    force: bool,
    progress: bool | str | Callable[[int, dict[str, float]], None],
    demos: Sequence[Demonstration] | None,
    figures: bool,
    t_start: float,
    stack: contextlib.ExitStack,
) -> LearnResult:
    ckpt_path = out / "checkpoint.npz" if out is not None else None
    state: dict[str, np.ndarray] | None = None
    meta: dict[str, Any] = {}
    if resume:
        assert ckpt_path is not None
        state, meta = _load_resume_state(ckpt_path, config)

    # Validate everything (task, backend, demonstrations) before writing anything.
    skill, demo_promp, demos_used, prior = build_skill(config, demos)
    task = skill.task
    from dereps.feasibility import speed_warnings

    notes = tuple(speed_warnings(skill, demo_promp))
    for note in notes:
        warnings.warn(note, DerepsWarning, stacklevel=3)
    digest = demos_digest(demos_used)
    task_sha = task_digest(config.task)
    if state is not None and meta.get("task_sha256", task_sha) != task_sha:
        saved = meta["config"].get("task")
        why = "its file was edited" if saved == config.task else f"that was {saved!r}"
        raise CheckpointError(
            f"the task {config.task!r} differs from the one the checkpoint was written with "
            f"({why}); resume with the same task file"
        )
    if state is not None and meta.get("demos_sha256", digest) != digest:
        raise CheckpointError(
            "the demonstrations differ from those the checkpoint was written with; "
            "resume with the same demonstrations"
        )
    search = config.make_optimizer(prior, demo_promp.demo_weights, skill.task.reward_supremum)
    if state is not None:
        try:
            search.set_state({k[7:]: v for k, v in state.items() if k.startswith("search.")})
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            raise CheckpointError(f"checkpoint {ckpt_path} does not fit this run: {_describe(exc)}") from None
    evaluate = _Evaluator(skill, checkpointed=out is not None)
    rng = np.random.default_rng(config.seed)
    search_rng = np.random.default_rng(rng.integers(2**63))
    header = _history_header(task)
    rows: list[list[float]] = []
    first_success: int | None = None
    max_kl = 0.0
    n_rollouts = 0
    wall_before = 0.0
    last_eval: Evaluation | None = None

    def mean_eval(update: int, intact: int | None = None) -> Evaluation:
        return evaluate(search.mean[None], update, mean=True, intact=intact)

    def row_for(update: int, ev: Evaluation, diag: Any) -> list[float]:
        base = {
            "update": update, "rollouts": n_rollouts, "mean_reward": float(ev.rewards[0]),
            "success": float(ev.success[0]),
        }
        if diag is not None:
            base.update(
                sample_reward_mean=diag.reward_mean, sample_reward_ci95=diag.reward_ci95,
                sample_reward_max=diag.reward_max, eta=diag.eta, kl=diag.kl, ess=diag.ess,
                entropy=diag.entropy, min_eig=diag.min_eig, alpha=diag.alpha,
                expanded=float(diag.expanded), accepted=float(bool(diag.accepted)),
            )
        else:
            base.update(entropy=search.distribution.entropy(), accepted=1.0)
        return history.row(header, {**ev.sample(0), **base})

    if state is not None:
        try:
            search_rng.bit_generator.state = json.loads(meta["rng"])
            rows = [list(map(float, r)) for r in np.atleast_2d(state["history"])]
        except (ValueError, TypeError, KeyError) as exc:
            raise CheckpointError(f"checkpoint {ckpt_path} does not fit this run: {_describe(exc)}") from None
        if not rows or len(rows[0]) != len(header) or len(rows) != search.updates + 1:
            raise CheckpointError(f"checkpoint {ckpt_path} does not fit this run (history of "
                                  f"{len(rows)} rows for {search.updates} updates)")
        first_success = meta["first_success"]
        max_kl = meta["max_kl"]
        n_rollouts = meta["n_rollouts"]
        wall_before = meta["wall_s"]
        last_eval = mean_eval(search.updates, intact=search.updates)
    else:
        last_eval = mean_eval(0)
        search.tell_mean(float(last_eval.rewards[0]))  # Algorithm 1: test the initial policy
        n_rollouts += 1
        rows.append(row_for(0, last_eval, None))
        if last_eval.success[0]:
            first_success = 0

    # Validated: now (and only now) the output directory is touched.
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        stack.enter_context(directory_lock(out))
        if not resume and not force:
            # again, under the lock: another run may have started here while this one was
            # being validated (the first check cannot hold a lock: it must write nothing)
            _check_out_dir(out, resume, force)
        if force:
            _clear_run(out)
        _remove_stale_temporaries(out)
        if resume:  # summary.json means "every other output is complete": not while resuming
            (out / "summary.json").unlink(missing_ok=True)
            fsync_dir(out)

    def save() -> None:
        if out is None or ckpt_path is None:
            return
        arrays = {f"search.{k}": v for k, v in search.get_state().items()}
        arrays["history"] = np.array(rows)
        with _interrupts_deferred():
            save_checkpoint(ckpt_path, arrays, {
                "config": config.to_json(), "rng": json.dumps(search_rng.bit_generator.state),
                "first_success": first_success, "max_kl": max_kl, "n_rollouts": n_rollouts,
                "wall_s": wall_before + _time.perf_counter() - t_start, "demos_sha256": digest,
                "task_sha256": task_sha, "updates": search.updates,
            })
            atomic_write_text(out / "history.csv", _csv_text(header, rows))

    if state is None:
        save()

    bar: Any = None
    if progress is True:
        bar = _Progress(config, task)
    elif progress == "plain":
        from dereps.progress import PlainProgress

        bar = PlainProgress(f"{task.name} {config.method} {config.backend}",
                            0 if config.optimizer == "condition" else config.max_updates,
                            tuple(task.thresholds))
    callback = progress if callable(progress) else None
    try:
        if bar is not None:
            bar.start(search.updates, rows[-1], header)
        done = first_success is not None and config.stop_at_threshold
        # learning from demonstration only: the conditioned ProMP is never updated
        limit = 0 if config.optimizer == "condition" else config.max_updates
        while search.updates < limit and not done:
            update = search.updates + 1
            W = search.ask(search_rng)
            ev = evaluate(W, update, mean=False)  # raises before the update is applied
            search.tell(W, ev.rewards)
            last_eval = mean_eval(update)  # Algorithm 1, "Testing"
            search.tell_mean(float(last_eval.rewards[0]))
            n_rollouts += W.shape[0] + 1
            diag = search.last_diagnostics
            if diag is not None and not diag.accepted:
                last_eval = mean_eval(update)  # revisiting restored the previous mean
                n_rollouts += 1
            if diag is not None and np.isfinite(diag.kl):
                max_kl = max(max_kl, diag.kl)
            rows.append(row_for(search.updates, last_eval, diag))
            if last_eval.success[0] and first_success is None:
                first_success = search.updates
            done = first_success is not None and config.stop_at_threshold
            save()
            if bar is not None:
                bar.advance(search.updates, rows[-1], header)
            if callback is not None:
                callback(search.updates, dict(zip(header, rows[-1], strict=True)))
    finally:
        if bar is not None:
            bar.stop()

    assert last_eval is not None
    result = LearnResult(
        task=task.name, backend=config.backend, method=config.method, seed=config.seed,
        updates=search.updates, rollouts=n_rollouts, success=bool(last_eval.success[0]),
        updates_to_threshold=first_success, metrics=last_eval.sample(0),
        reward=float(last_eval.rewards[0]), wall_s=wall_before + _time.perf_counter() - t_start,
        max_kl=max_kl, shape=shape_metrics(demo_promp, skill, search.mean),
        warnings=notes, out_dir=str(out) if out is not None else None, history_header=tuple(header),
        history=tuple(tuple(r) for r in rows), trajectory=skill.command(search.mean[None]).pos[0],
        initial_trajectory=skill.command(prior.mean[None]).pos[0],
    )
    if out is not None:
        _write_outputs(out, config, skill, demo_promp, demos_used, search, header, rows, result,
                       figures)
    return result


def _write_outputs(out: Path, config: LearnConfig, skill: Skill, demo_promp: ProMP,
                   demos: Sequence[Demonstration], search: Optimizer, header: list[str],
                   rows: list[list[float]], result: LearnResult, figures: bool) -> None:
    from dereps.demos.io import save_demonstrations

    promp = skill.promp
    atomic_write_text(out / "history.csv", _csv_text(header, rows))  # also after a resume
    atomic_write_bytes(out / "policy.npz", npz_bytes({
        "mean": search.mean, "cov": search.distribution.cov,
        "dof_names": np.array(promp.layout.names), "n_basis": np.array(promp.n_basis),
        "basis_width": np.array(promp.basis.h), "basis_margin": np.array(promp.basis.margin),
        "duration": np.array(skill.task.duration),
    }))
    cmd = skill.command(search.mean[None])
    ro = skill.rollout(search.mean[None])
    atomic_write_bytes(out / "trajectory.npz", npz_bytes({
        "time": cmd.time, "command_pos": cmd.pos[0], "command_quat": cmd.quat[0],
        "ee_pos": ro.ee_pos[0], "ee_quat": ro.ee_quat[0], "joint_pos": ro.joint_pos[0],
        "object_pos": ro.object_pos[0], "object_quat": ro.object_quat[0],
        "object_names": np.array(ro.object_names), "base_pos": ro.base_pos[0],
        "base_quat": ro.base_quat[0],
    }))
    save_demonstrations(demos, out / "demos.npz")
    if figures:
        try:
            from dereps import plots

            plots.learning_figures(out, skill, demo_promp, demos, search.mean, header, rows)
        except ImportError as exc:  # matplotlib is an extra
            sys.stderr.write(f"warning: figures skipped ({_describe(exc)})\n")
    summary = result.to_json()
    summary["config"] = config.to_json()
    # Last: a summary.json means every other output of the run is complete.
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")


class _Progress:
    """A rich progress bar: update, reward of the mean, best metric, ETA."""

    def __init__(self, config: LearnConfig, task: TaskSpec) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        self.metric = next(iter(task.thresholds))
        self.best = np.inf
        self.p = Progress(
            TextColumn(f"[bold]{task.name}[/] {config.method} {config.backend}"),
            BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
            TimeRemainingColumn(),
        )
        self.total = config.max_updates

    def _info(self, row: list[float], header: list[str]) -> str:
        d = dict(zip(header, row, strict=True))
        self.best = min(self.best, d.get(self.metric, np.inf))
        return f"r(mean)={d['mean_reward']:.4g} best {self.metric}={self.best:.3g}"

    def start(self, done: int, row: list[float], header: list[str]) -> None:
        self.p.start()
        self.id = self.p.add_task("learn", total=self.total, completed=done,
                                  info=self._info(row, header))

    def advance(self, done: int, row: list[float], header: list[str]) -> None:
        self.p.update(self.id, completed=done, info=self._info(row, header))

    def stop(self) -> None:
        self.p.stop()


def history_fields() -> tuple[str, ...]:
    """Names of the fixed history columns (metrics follow)."""
    return HISTORY_BASE


