"""What a benchmark is: methods x seeds on one task and backend (:class:`BenchConfig`).

Its checks refuse a bad benchmark before any run starts (a bad task, method,
option or demonstrations file must not become seeds x methods failed runs);
:meth:`BenchConfig.specs` turns it into one plain-dict run spec per
(method, seed), what a worker (:mod:`dereps.bench.worker`) runs and what the
record store (:mod:`dereps.bench.store`) compares to resume.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from dereps.errors import ConfigError, DerepsWarning, UnknownNameError
from dereps.learn import METHODS, LearnConfig
from dereps.limits import MAX_SEEDS, check_learning

__all__ = ["BENCH_METHODS", "BenchConfig", "option_used_by"]


BENCH_METHODS = (*(m for m in METHODS if m != "promp-condition"), "dapg", "promp-condition")


@dataclass(frozen=True)
class BenchConfig:
    """A benchmark: methods x seeds on one task and backend.

    Parameters
    ----------
    task : str
        Built-in task name or TOML path.
    methods : tuple of str
        Names from :data:`BENCH_METHODS`.
    seeds : int
        Runs per method, seeds ``seed_start .. seed_start + seeds - 1``.
    backend : str
    max_updates, rollouts : int or None
    kl_bound : float or None
        Given: every method runs with it.  None: each method its own, as
        ``dereps learn --method M`` runs it (the task's ``[learn]`` and
        ``[learn.M]``, the method's defaults:
        :meth:`dereps.learn.LearnConfig.for_task`); :meth:`method_config`
        says what each method runs with, and ``results.json`` records it.
    options : mapping of str to value
        Further options of :class:`~dereps.learn.LearnConfig` for every
        method (``dereps bench --set KEY=VALUE``), e.g. ``gn_cov_rate`` or
        ``cov_floor``; a method an option does not fit is refused, as is an
        option none of the methods uses (one some ignore is warned about once:
        :func:`option_used_by`).
    workers : int or None
        Local worker processes (default: all cores).
    ray : str or None
        Ray address (``"auto"``, ``"local"`` for a new local cluster, or
        ``"ray://..."``); None runs on local processes.
    seed_start : int
        First seed (>= 0).
    demos : str or None
        Demonstrations for every method and run (``.npz``, ``.h5`` or a CSV
        directory, readable by every worker at this path); None: the task's
        synthetic demonstrator (seeded per run).  The benchmark records the
        path and the digest of the arrays (:func:`dereps.learn.demos_digest`).
    """

    task: str = "assembly"
    methods: tuple[str, ...] = ("dereps", "reps")
    seeds: int = 50
    backend: str = "kinematic"
    max_updates: int | None = None
    rollouts: int | None = None
    kl_bound: float | None = None
    workers: int | None = None
    ray: str | None = None
    seed_start: int = 0
    demos: str | None = None
    options: Any = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.methods, str) or not all(isinstance(m, str) for m in self.methods):
            raise ConfigError(f"methods must be a sequence of method names, got {self.methods!r}")
        object.__setattr__(self, "methods", tuple(self.methods))
        if not self.methods:
            raise ConfigError("at least one method is needed")
        if not isinstance(self.options, dict) or not all(isinstance(k, str) for k in self.options):
            raise ConfigError(f"options must be a mapping of option names to values, got {self.options!r}")
        fixed = ("task", "backend", "seed", "demos", "threads", "max_updates", "rollouts", "kl_bound",
                 "optimizer", "revisit", "expand", "buffer", "lfd")
        from dereps.learn.config import OPTIONS

        for k in self.options:
            if k in fixed or k not in OPTIONS:
                valid = ", ".join(o for o in OPTIONS if o not in fixed)
                raise ConfigError(f"option {k!r} cannot be set for a benchmark; valid options are: {valid}")
        object.__setattr__(self, "options", dict(self.options))
        for name in ("seeds", "seed_start") + tuple(
                n for n in ("max_updates", "rollouts") if getattr(self, n) is not None):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ConfigError(f"{name} must be an integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.workers is not None and (isinstance(self.workers, bool) or not isinstance(self.workers, (int, np.integer))):
            raise ConfigError(f"workers must be an integer, got {self.workers!r}")
        if self.ray is not None and not isinstance(self.ray, str):
            raise ConfigError(f"ray must be an address string, got {self.ray!r}")
        for m in self.methods:
            if m not in BENCH_METHODS:
                raise UnknownNameError("method", m, BENCH_METHODS)
        # validates backend, K, epsilon, max_updates and the options for every method
        configs = {m: self.method_config(m) for m in self.methods}
        self._check_option_users()
        if len(set(self.methods)) != len(self.methods):
            raise ConfigError(f"methods are repeated: {self.methods}")
        if "dapg" in self.methods and self.backend != "kinematic":
            raise ConfigError(
                "dapg runs on the step-based kinematic task only (dereps/DualArm*-v0); "
                "use --backend kinematic or drop --method dapg"
            )
        if int(self.seeds) != self.seeds or self.seeds < 1:
            raise ConfigError(f"seeds must be an integer >= 1, got {self.seeds}")
        if self.seeds > MAX_SEEDS:
            raise ConfigError(f"seeds must be <= {MAX_SEEDS}, got {self.seeds}")
        if self.seed_start < 0:
            raise ConfigError(f"seed_start must be >= 0, got {self.seed_start}")
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"workers must be >= 1, got {self.workers}")
        # and the task, here: a bad task name or file must not become seeds x methods failed runs
        from dereps.learn import check_reachable, check_timing
        from dereps.tasks.reward import check_thresholds
        from dereps.tasks.spec import load_task

        task = load_task(self.task)
        for c in configs.values():
            check_learning(rollouts=c.rollouts, n_basis=c.n_basis, n_arms=task.n_arms,
                           n_steps=task.n_steps)
        check_thresholds(task)
        check_timing(task)
        check_reachable(task, task.rig.build())
        if self.demos is not None:
            if not isinstance(self.demos, str) or not self.demos:
                raise ConfigError(f"demos must be a path, got {self.demos!r}")
            self._check_demos(task)  # readable, valid and fit for the task, before any run starts
        else:
            from dereps.skill import require_demonstrator

            require_demonstrator(task)

    def _check_option_users(self) -> None:
        """Refuse an option no method of the benchmark uses; warn once if some ignore it."""
        for k in self.options:
            users = [m for m in self.methods if option_used_by(k, m)]
            if not users:
                valid = [m for m in BENCH_METHODS if option_used_by(k, m)]
                raise ConfigError(f"--set {k}: none of the methods {', '.join(self.methods)} uses "
                                  f"it; it is used by: {', '.join(valid)}")
            ignored = [m for m in self.methods if m not in users]
            if ignored:
                warnings.warn(f"--set {k} applies to {', '.join(users)} only; "
                              f"{', '.join(ignored)} ignore{'s' if len(ignored) == 1 else ''} it",
                              DerepsWarning, stacklevel=4)

    def _check_demos(self, task: Any) -> None:
        """Refuse demonstrations that cannot fit ``task`` (as every run would, twice)."""
        from dereps.demos.io import load_demonstrations
        from dereps.demos.timing import apply_timing
        from dereps.errors import DemonstrationError

        assert self.demos is not None  # called only with demonstrations
        demos = load_demonstrations(self.demos)
        if len(demos) < 2:
            raise DemonstrationError(f"{self.demos}: at least 2 demonstrations are needed, got "
                                     f"{len(demos)}; no run was started")
        if demos[0].n_arms != task.n_arms:
            raise DemonstrationError(f"{self.demos}: the demonstrations have {demos[0].n_arms} "
                                     f"arms, task {task.name!r} has {task.n_arms}; no run was "
                                     "started")
        apply_timing(tuple(demos), task.timing.timing, task.timing.idle_speed,
                     task.timing.max_duration_ratio)

    def method_config(self, method: str) -> LearnConfig:
        """The :class:`~dereps.learn.LearnConfig` of ``method``'s run with the first seed.

        ``dapg`` takes its ``max_updates`` from the REPS run's and its
        ``rollouts`` (episodes per update) from ``--rollouts``, else hand_dapg's
        batch size (:data:`~dereps.baselines.dapg.run.EPISODES_PER_UPDATE`).
        """
        overrides = dict(self.options) if method != "dapg" else {}
        rollouts = self.rollouts
        if method == "dapg" and rollouts is None:
            from dereps.baselines.dapg.run import EPISODES_PER_UPDATE

            rollouts = EPISODES_PER_UPDATE
        return LearnConfig.for_task(
            self.task, method="reps" if method == "dapg" else method, backend=self.backend,
            seed=self.seed_start, max_updates=self.max_updates, rollouts=rollouts,
            kl_bound=self.kl_bound, **overrides)

    def recorded_options(self) -> dict[str, Any]:
        """``max_updates``, ``rollouts``, ``kl_bound`` as ``results.json`` records them.

        The given value, else the methods' common value, else None (they
        differ: each method's are in its ``config``); ``max_updates`` is
        then the largest (the length of the figures' update axis).
        """
        configs = [self.method_config(m) for m in self.methods]
        out: dict[str, Any] = {}
        for name in ("max_updates", "rollouts", "kl_bound"):
            given = getattr(self, name)
            values = {getattr(c, name) for c in configs}
            out[name] = given if given is not None else (
                values.pop() if len(values) == 1 else max(values) if name == "max_updates" else None)
        return out

    def demos_sha256(self) -> str | None:
        """Digest of the demonstrations' arrays (None: synthetic demonstrations)."""
        if self.demos is None:
            return None
        from dereps.demos.io import load_demonstrations
        from dereps.learn import demos_digest

        return demos_digest(load_demonstrations(self.demos))

    def specs(self) -> list[dict[str, Any]]:
        """One plain-dict run spec per (method, seed)."""
        from dereps.tasks.spec import task_digest

        base = {k: v for k, v in asdict(self).items()
                if k not in ("methods", "seeds", "workers", "ray", "seed_start")}
        base["task_sha256"] = task_digest(self.task)  # an edited task file is another benchmark
        base["demos_sha256"] = self.demos_sha256()  # so are other demonstrations
        out = []
        for m in self.methods:
            c = self.method_config(m)
            own = dict(base, max_updates=c.max_updates, rollouts=c.rollouts, kl_bound=c.kl_bound)
            out += [dict(own, method=m, seed=s) for s in self.seed_range]
        return out

    @property
    def seed_range(self) -> range:
        """The seeds of the benchmark."""
        return range(self.seed_start, self.seed_start + self.seeds)


#: Options of a run that only some methods use, by the switch or optimiser that uses them
#: (the others are used by every method but dapg, which takes none).
_OPTION_USERS: dict[str, str] = {
    **dict.fromkeys(("expansion_factor", "expansion_threshold", "expansion_window"), "expand"),
    **dict.fromkeys(("buffer_mix", "buffer_capacity", "buffer_decay"), "buffer"),
    "revisit_mode": "revisit", "cov_floor": "reps",
    **dict.fromkeys(("cmaes_sigma0", "cmaes_diagonal"), "cmaes"),
    **dict.fromkeys(("prompt_learning_rate", "prompt_sigma0"), "prompt"),
    **dict.fromkeys(("gn_cov_rate", "gn_reuse", "gn_trim", "gn_trust_region", "gn_weighting",
                     "gn_sampling", "gn_reference", "gn_tolerance", "gn_line_search",
                     "gn_line_search_tolerance"), "gauss-newton"),
}


def option_used_by(option: str, method: str) -> bool:
    """Whether ``method`` (of :data:`BENCH_METHODS`) uses ``--set`` option ``option``.

    ``dapg`` uses none (it runs with its released code's defaults); the
    options of a search mechanism are used by the methods that switch it on,
    those of an optimiser by the methods that run it.
    """
    if method not in METHODS:
        return False
    optimizer, revisit, expand, buffer, _ = METHODS[method]
    user = _OPTION_USERS.get(option)
    if user is None:
        return True
    return {"expand": expand, "buffer": buffer, "revisit": revisit}.get(user, optimizer == user)
