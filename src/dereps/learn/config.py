"""The configuration of a learning run and the table of methods.

A :class:`LearnConfig` holds everything that determines a run (the same
config and seed give the same numbers); :data:`METHODS` names the
combinations of optimiser and search mechanisms the paper compares.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from dereps.errors import (
    ConfigError,
    TaskFileError,
    UnknownNameError,
)
from dereps.limits import check_counts
from dereps.search import REPS, BufferConfig, ExpandedSearch, Gaussian, Optimizer, REPSConfig
from dereps.tasks.spec import load_task

__all__ = ["LearnConfig", "METHODS", "SWITCHES", "OPTIMIZERS", "config_for_method"]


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
