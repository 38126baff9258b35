"""A whole DAPG run on a task: behaviour cloning, updates, the benchmark record."""

from __future__ import annotations

import time as _time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dereps import history
from dereps.baselines.dapg.agent import DAPG
from dereps.baselines.dapg.config import DAPGConfig
from dereps.errors import ConfigError, InvalidInputError
from dereps.layout import poses_to_dofs
from dereps.promp import GaussianBasis, ProMP
from dereps.skill import Skill, shape_metrics, synthesize_demos
from dereps.tasks.reward import evaluate, metric_names
from dereps.tasks.spec import TaskSpec, load_task

__all__ = ["DAPGResult", "run_dapg", "EPISODES_PER_UPDATE"]

#: Episodes per DAPG update by default: hand_dapg's batch size (``dapg.txt``: 200 trajectories).
EPISODES_PER_UPDATE = 200


@dataclass(frozen=True)
class DAPGResult:
    """What a DAPG run achieved.

    Index ``k`` of the per-update arrays is the policy after ``k`` updates
    (``k = 0``: the behaviour-cloned policy, or the resumed state's policy).

    Attributes
    ----------
    task : str
    seed : int
    n_updates : int
        Updates performed in this call.
    n_episodes : int
        Episodes per update ``K``.
    mean_reward : ndarray, shape (n_updates + 1,)
        Task reward of the mean-action (deterministic) episode of each policy.
    sample_return_mean, sample_return_max, sample_return_ci95 : ndarray, shape (n_updates,)
        Mean, best and 95 % half-width (``1.96 std / sqrt(K)``) of the returns
        of the ``K`` stochastic episodes of update ``k + 1`` (sampled with policy ``k``).
    mean_metrics : tuple of dict
        Task metrics of each mean-action episode (n_updates + 1), SI units.
    mean_success : ndarray of bool, shape (n_updates + 1,)
    updates_to_threshold : int or None
        First ``k`` (counted from the start of the run, ``first_update`` on
        resume) whose mean-action episode meets the task thresholds.
    final_metrics : dict
    final_reward : float
    trajectory : ndarray, shape (G, A, 3)
        Commanded TCP positions of the final mean-action episode, m (Fig. 9).
    ee_trajectory : ndarray, shape (G, A, 3)
        Achieved TCP positions of that episode, m.
    initial_trajectory : ndarray, shape (G, A, 3)
        Commanded TCP positions of the first policy's mean-action episode
        (the behaviour-cloned policy on a fresh run), m.
    lfd_trajectory : ndarray, shape (G, A, 3)
        Commanded TCP positions of the mean of the demonstrations' ProMP
        (``n_basis`` basis functions per DoF, as a REPS run of the same seed
        starts from), m: the "LfD" curve of Fig. 9.
    shape : dict
        Shape of the final command against the demonstrations:
        :func:`dereps.skill.shape_metrics` (``mahalanobis``,
        ``shape_distance_m``) of its projection on the ProMP basis (ridge
        regression of the commanded poses, Eq. 4), and ``projection_rms_m``,
        the RMS position residual of that projection.
    diagnostics : tuple of dict
        :meth:`DAPG.update`'s record of every update.
    bc_loss : tuple of float
        BC loss before and after cloning (NaN when resumed).
    replay_metrics : dict
        What the start is measured against: the task metrics of the
        demonstrations replayed in the stepper (``DAPG.demo_rollout``, each
        from its own first pose), their median over the demonstrations (SI
        units), and ``success_rate``, the fraction that meets the thresholds.
    time_per_update_s : float
        Mean wall time of an update: sampling, update, value fit and the
        mean-action test episode.
    wall_s : float
    state : dict of ndarray
        :meth:`DAPG.get_state` at the end (pass to ``run_dapg(state=...)`` to continue).
    first_update : int
        Updates already done by the state the run started from (0 for a fresh run).
    config : DAPGConfig
    """

    task: str
    seed: int
    n_updates: int
    n_episodes: int
    mean_reward: NDArray[np.float64]
    sample_return_mean: NDArray[np.float64]
    sample_return_max: NDArray[np.float64]
    sample_return_ci95: NDArray[np.float64]
    mean_metrics: tuple[dict[str, float], ...]
    mean_success: NDArray[np.bool_]
    updates_to_threshold: int | None
    final_metrics: dict[str, float]
    final_reward: float
    trajectory: NDArray[np.float64] = field(repr=False)
    ee_trajectory: NDArray[np.float64] = field(repr=False)
    initial_trajectory: NDArray[np.float64] = field(repr=False)
    lfd_trajectory: NDArray[np.float64] = field(repr=False)
    shape: dict[str, float] = field(default_factory=dict)
    diagnostics: tuple[dict[str, float], ...] = field(default=(), repr=False)
    bc_loss: tuple[float, float] = (float("nan"), float("nan"))
    replay_metrics: dict[str, float] = field(default_factory=dict)
    time_per_update_s: float = float("nan")
    wall_s: float = 0.0
    state: dict[str, NDArray[Any]] = field(default_factory=dict, repr=False, compare=False)
    first_update: int = 0
    config: DAPGConfig = field(default_factory=lambda: DAPGConfig())

    #: Columns of :meth:`to_record`'s history before the task metrics (:mod:`dereps.history`).
    HISTORY_BASE = history.base_columns(history.DAPG_COLUMNS)

    def to_record(self, task: TaskSpec | None = None) -> dict[str, Any]:
        """The run as a benchmark record (the keys of a ``dereps learn`` summary).

        Parameters
        ----------
        task : TaskSpec, optional
            The task of the run (orders the metric columns as
            :func:`dereps.tasks.reward.metric_names` does); must have the
            run's name.

        Returns
        -------
        dict
            ``task``, ``backend`` (``"kinematic"``), ``method`` (``"dapg"``),
            ``seed``, ``updates``, ``rollouts`` (episodes run: ``K`` per
            update plus one mean-action test per policy), ``success``,
            ``updates_to_threshold``, ``metrics``, ``reward``, ``wall_s``,
            ``max_kl`` (largest realised mean KL of an update), ``shape``,
            ``history`` (``header`` and ``rows`` of :mod:`dereps.history`
            with :data:`~dereps.history.DAPG_COLUMNS`: one row per policy
            ``k``; the sample columns of row 0 are NaN), ``trajectory``,
            ``initial_trajectory`` (the demonstrations' ProMP mean, as for the
            REPS methods), ``bc_trajectory``, ``bc_loss``, ``replay_metrics``,
            ``time_per_update_s``, ``n_episodes`` and ``config``.  Arrays are
            numpy; ``json.dumps(..., default=...)`` of the benchmark converts them.

        Raises
        ------
        InvalidInputError
            ``task`` is not the run's task.
        """
        if task is not None:
            if not isinstance(task, TaskSpec) or task.name != self.task:
                raise InvalidInputError(
                    f"the record of a run on {self.task!r} needs that task, got "
                    f"{getattr(task, 'name', task)!r}"
                )
            names = [m for m in metric_names(task) if m in self.final_metrics]
        else:
            names = list(self.final_metrics)
        K = self.n_episodes
        header = history.header(history.DAPG_COLUMNS, names)
        rows = []
        for i, metrics in enumerate(self.mean_metrics):
            d = self.diagnostics[i - 1] if i > 0 else {}
            values = {
                **{m: metrics[m] for m in names}, **{c: d[c] for c in history.DAPG_COLUMNS if c in d},
                "update": self.first_update + i, "rollouts": i * K + i + 1,
                "mean_reward": float(self.mean_reward[i]), "success": float(self.mean_success[i]),
            }
            for stat in ("mean", "ci95", "max"):
                if f"sample_return_{stat}" in d:
                    values[f"sample_reward_{stat}"] = d[f"sample_return_{stat}"]
            rows.append(history.row(header, values))
        kls = [d["kl"] for d in self.diagnostics]
        return {
            "task": self.task, "backend": "kinematic", "method": "dapg", "seed": self.seed,
            "updates": self.first_update + self.n_updates,
            "rollouts": self.n_updates * K + self.n_updates + 1,
            "success": bool(self.mean_success[-1]),
            "updates_to_threshold": self.updates_to_threshold,
            "metrics": dict(self.final_metrics), "reward": float(self.final_reward),
            "wall_s": float(self.wall_s), "max_kl": float(max(kls)) if kls else 0.0,
            "shape": dict(self.shape),
            "history": {"header": header, "rows": rows},
            "trajectory": self.trajectory, "initial_trajectory": self.lfd_trajectory,
            "bc_trajectory": self.initial_trajectory, "bc_loss": list(self.bc_loss),
            "replay_metrics": dict(self.replay_metrics),
            "time_per_update_s": float(self.time_per_update_s), "n_episodes": K,
            "config": asdict(self.config),
        }


def _shape_of_command(
    task: TaskSpec, demos: Sequence[Any], n_basis: int, pos: NDArray[np.float64],
    quat: NDArray[np.float64],
) -> tuple[NDArray[np.float64], dict[str, float]]:
    """The demonstrations' ProMP mean positions (G, A, 3) and the shape metrics of a command."""
    promp = ProMP.fit_poses(demos, basis=GaussianBasis(n_basis))
    skill = Skill(task, promp, backend=None)
    lfd = skill.command(promp.mean[None])
    ref = np.asarray(demos[0].poses, dtype=float)[0, :, 3:]
    dofs = poses_to_dofs(np.concatenate([pos, quat], axis=-1), ref)
    w, _ = ProMP.fit_weights(task.time, dofs, promp.basis)
    shape = shape_metrics(promp, skill, w)
    rep, _ = promp.trajectories(w[None], skill.phases, task.duration)
    pos_idx = list(promp.layout.groups["pos"])
    resid = rep[0][:, pos_idx].reshape(pos.shape) - pos
    shape["projection_rms_m"] = float(np.sqrt(np.mean(np.sum(resid**2, axis=-1))))
    return lfd.pos[0].copy(), shape


def run_dapg(
    task: str | TaskSpec,
    *,
    seed: int,
    n_updates: int,
    n_episodes: int = EPISODES_PER_UPDATE,
    demos: Sequence[Any] | None = None,
    callback: Callable[[int, dict[str, Any], DAPG], None] | None = None,
    config: DAPGConfig | None = None,
    state: dict[str, NDArray[Any]] | None = None,
    stop_at_threshold: bool = False,
    n_basis: int = 30,
) -> DAPGResult:
    """Behaviour cloning, then ``n_updates`` DAPG updates of ``n_episodes`` episodes each.

    Parameters
    ----------
    task : str or TaskSpec
    seed : int
        Seeds everything (>= 0): ``root = default_rng(seed)``; the first draw
        seeds the demonstrator (as :func:`dereps.learn.build_skill` does, so
        the demonstrations equal a REPS run's with the same seed), the second
        the agent's generator.
    n_updates : int
        Policy updates to perform (>= 0).
    n_episodes : int
        Episodes per update (``rl_num_traj`` = 200 of hand_dapg's ``dapg.txt``), >= 2.
    demos : sequence of Demonstration, optional
        Default: the task's synthetic demonstrator.
    callback : callable, optional
        ``callback(k, record, agent)`` after update ``k`` (and ``k = 0`` after
        BC); ``record`` has ``mean_reward``, ``success``, the metrics and the
        update's diagnostics; ``agent.get_state()`` checkpoints.
    config : DAPGConfig, optional
    state : dict, optional
        An agent state (``DAPGResult.state`` or ``agent.get_state()``) to
        continue from instead of cloning: the result equals the
        corresponding part of an uninterrupted run.
    stop_at_threshold : bool
        Stop at the first update whose mean-action episode meets the thresholds.
    n_basis : int
        Basis functions per DoF of the demonstrations' ProMP that the shape
        metrics and the LfD trajectory refer to (not used by DAPG itself).

    Returns
    -------
    DAPGResult

    Raises
    ------
    ConfigError
        Bad ``seed``, ``n_updates``, ``n_episodes``, ``n_basis`` or ``config``.
    """
    t_start = _time.perf_counter()
    for name, v, lo in (("seed", seed, 0), ("n_updates", n_updates, 0),
                        ("n_episodes", n_episodes, 2), ("n_basis", n_basis, 2)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
            raise ConfigError(f"{name} must be an integer >= {lo}, got {v!r}")
    spec = task if isinstance(task, TaskSpec) else load_task(task)
    root = np.random.default_rng(int(seed))
    demo_rng = np.random.default_rng(root.integers(2**63))
    if demos is None:
        demos = synthesize_demos(spec, demo_rng)
    demos = tuple(demos)
    agent = DAPG(spec, demos, config, rng=np.random.default_rng(root.integers(2**63)))
    if state is None:
        bc = agent.behavior_clone()
    else:
        agent.set_state(state)
        bc = (float("nan"), float("nan"))
    first = agent.iteration

    mean_r: list[float] = []
    metrics: list[dict[str, float]] = []
    success: list[bool] = []
    diags: list[dict[str, float]] = []
    t_updates: list[float] = []
    first_success: int | None = None

    def test(k: int, diag: dict[str, float] | None) -> Any:
        nonlocal first_success
        _, _, ev, ro = agent.run_episodes(1, deterministic=True)
        mean_r.append(float(ev.rewards[0]))
        metrics.append(ev.sample(0))
        success.append(bool(ev.success[0]))
        if ev.success[0] and first_success is None:
            first_success = k
        if callback is not None:
            rec = {"mean_reward": mean_r[-1], "success": success[-1], **metrics[-1], **(diag or {})}
            callback(k, rec, agent)
        return ro

    ro0 = test(first, None)
    ro = ro0
    for k in range(first + 1, first + n_updates + 1):
        if stop_at_threshold and first_success is not None:
            break
        t0 = _time.perf_counter()
        obs, act, ev, ro_k = agent.run_episodes(n_episodes)
        diags.append(agent.update(obs, act, ev.rewards, agent.step_rewards(ro_k, ev)))
        ro = test(k, diags[-1])
        t_updates.append(_time.perf_counter() - t0)

    replay = evaluate(spec, agent.demo_rollout)
    replay_metrics = {k: float(np.median(v)) for k, v in replay.metrics.items()}
    replay_metrics["success_rate"] = float(np.mean(replay.success))
    lfd, shape = _shape_of_command(spec, demos, n_basis, ro.info["command_pos"][0],
                                   ro.info["command_quat"][0])
    return DAPGResult(
        task=spec.name, seed=int(seed), n_updates=len(diags), n_episodes=int(n_episodes),
        mean_reward=np.array(mean_r),
        sample_return_mean=np.array([d["sample_return_mean"] for d in diags]),
        sample_return_max=np.array([d["sample_return_max"] for d in diags]),
        sample_return_ci95=np.array([d["sample_return_ci95"] for d in diags]),
        mean_metrics=tuple(metrics), mean_success=np.array(success, dtype=bool),
        updates_to_threshold=first_success, final_metrics=dict(metrics[-1]),
        final_reward=mean_r[-1], trajectory=ro.info["command_pos"][0].copy(),
        ee_trajectory=ro.ee_pos[0].copy(), initial_trajectory=ro0.info["command_pos"][0].copy(),
        lfd_trajectory=lfd, shape=shape, diagnostics=tuple(diags), bc_loss=bc,
        replay_metrics=replay_metrics,
        time_per_update_s=float(np.mean(t_updates)) if t_updates else float("nan"),
        wall_s=_time.perf_counter() - t_start, state=agent.get_state(), first_update=first,
        config=agent.config,
    )
