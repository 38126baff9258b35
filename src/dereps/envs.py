"""Gymnasium environments of the dereps tasks.

Step-based environments (:class:`DualArmAssembly`, :class:`DualArmGrasp`,
generally :class:`DualArmTaskEnv`) run one episode of a task on the
kinematic execution model through :class:`dereps.sim.stepper.TaskStepper`;
:class:`EpisodicProMPEnv` is the paper's episodic view (one action = one
ProMP weight vector = one whole rollout).

Registered ids (at import of this module, and by :func:`register_envs`)::

    dereps/DualArmAssembly-v0     DualArmAssembly()      (task "assembly")
    dereps/DualArmGrasp-v0        DualArmGrasp()         (task "grasp")

Step-based environments
-----------------------
Episode
    ``G - 1`` control steps of ``dt = duration / (G - 1)`` (99 steps of
    40.4 ms on the built-in tasks), from the rig's initial TCP poses (or the
    poses given in ``reset(options={"initial_pos": (A, 3), "initial_quat":
    (A, 4)})``), joints at rest.
Action
    ``Box(-b, b, (6 A,), float32)``: for each arm (arm-major) the TCP pose
    increment ``[dx, dy, dz, rx, ry, rz]`` of this control step in the
    world frame -- translation in m (``b = pos_bound``, default 0.05 m), rotation
    vector in rad (``b = rot_bound``, default 0.25 rad).  Out-of-range
    components are clipped (see :mod:`dereps.sim.stepper`).
Observation
    ``Box(float32)`` of size ``ObservationLayout(A, O).size`` (61 for
    assembly, 52 for grasp), in this order: joint angles ``7 A`` (rad),
    joint velocities ``7 A`` (rad/s), phase ``t / duration`` (1), commanded
    TCP positions ``3 A`` (m) and quaternions ``4 A`` (w, x, y, z), object
    positions ``3 O`` (m) and quaternions ``4 O``, attached flags ``O A``
    (object-major, 1.0 where object ``o`` is held by arm ``a``).  Bounds:
    joint limits, velocity limits, [0, 1] for the phase and the flags,
    [-1, 1] for quaternion components, +-10 m for positions.
Reward (sparse)
    0 at every step except the last, where it is the task's episodic reward
    ``evaluate(task, rollout).rewards[0]`` (Eq. 34 for assembly, Eq. 33 with
    the grasp and goal terms for grasp).  The return of an episode is
    therefore exactly the task reward of its rollout, the number the
    episodic optimisers maximise.
Termination
    The time limit is reported as ``truncated=True`` at the last step;
    ``terminated`` is never True except on failure: an IK failure (the
    command left the reachable workspace) or a non-finite state.  Then the
    episode is finished internally by holding the command, the step's
    reward is the task reward of that (failed) rollout, and
    ``info["failed"]`` is True with ``info["failure"]`` the reason
    (``terminate_on_failure=False`` executes failed episodes to the end
    instead, as the episodic backends do).
Errors
    :class:`~dereps.errors.InvalidInputError` for an action of the wrong size,
    a non-numeric or non-finite action, unknown or malformed ``reset``
    options, and stepping a finished episode (call ``reset``).

Registration
    Importing this module registers the ids; ``gym.make("dereps.envs:
    dereps/DualArmAssembly-v0")`` imports it first (the older module path
    ``dereps.tasks.envs`` still works, with a DeprecationWarning).  Gymnasium 1.x no
    longer loads ``gymnasium.envs`` entry points of installed packages, so
    the package declares none.  The ids are registered without
    ``max_episode_steps``: the environments end their episodes themselves
    (the horizon comes from the task file).
Info
    ``step``, ``phase``, ``ik_ok``, ``clipped`` every step; at the end also
    ``reward``, ``metrics`` (the task metrics, SI units), ``success``,
    ``failed`` and ``failure``; the episode's :class:`~dereps.sim.rollout.Rollout`
    is kept as ``env.last_rollout`` (and its evaluation as ``env.last_evaluation``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from dereps.errors import ConfigError, InvalidInputError
from dereps.sim.kinematic import KinematicBackend
from dereps.sim.rollout import Rollout
from dereps.sim.stepper import POS_BOUND, ROT_BOUND, TaskStepper
from dereps.tasks.reward import Evaluation, evaluate
from dereps.tasks.spec import TaskSpec, load_task

__all__ = [
    "DualArmTaskEnv",
    "DualArmAssembly",
    "DualArmGrasp",
    "EpisodicProMPEnv",
    "register_envs",
    "ENV_IDS",
]

#: Registered environment ids and their entry points.
ENV_IDS: dict[str, str] = {
    "dereps/DualArmAssembly-v0": "dereps.envs:DualArmAssembly",
    "dereps/DualArmGrasp-v0": "dereps.envs:DualArmGrasp",
}


def register_envs() -> None:
    """Register the step-based environments with Gymnasium (idempotent)."""
    for env_id, entry in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry)


def _task(task: str | TaskSpec) -> TaskSpec:
    return task if isinstance(task, TaskSpec) else load_task(task)


class DualArmTaskEnv(gym.Env):
    """A task as a step-based Gymnasium environment (see the module docstring).

    Parameters
    ----------
    task : str or TaskSpec
        Built-in task name, TOML path or a parsed task.
    pos_bound, rot_bound : float
        Action bounds per component, m and rad per control step (rounded to
        float32, the action space's precision).
    terminate_on_failure : bool
        End the episode (``terminated=True``) at the first IK failure or
        non-finite action/state.
    backend_options : dict, optional
        Keyword options of the :class:`~dereps.sim.kinematic.KinematicBackend`
        (``tau``, ``substeps``, ``ik_options``).
    render_mode : None
        Rendering is not supported.

    Attributes
    ----------
    task : TaskSpec
    stepper : TaskStepper
        The single-episode stepper (``N = 1``).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        task: str | TaskSpec = "assembly",
        *,
        pos_bound: float = POS_BOUND,
        rot_bound: float = ROT_BOUND,
        terminate_on_failure: bool = True,
        backend_options: dict[str, Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        if render_mode is not None:
            raise ConfigError(f"render_mode {render_mode!r} is not supported (use None)")
        self.render_mode = None
        self.task = _task(task)
        backend = KinematicBackend(self.task.rig.build(), self.task.scene, **(backend_options or {}))
        # the bounds rounded to float32, so that the Box's limits are exactly the clipping bounds
        # (an action on the Box's boundary is not "clipped")
        for name, v in (("pos_bound", pos_bound), ("rot_bound", rot_bound)):
            if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
                raise ConfigError(f"{name} must be a number > 0, got {v!r}")
        self.stepper = TaskStepper(self.task, backend=backend,
                                   pos_bound=float(np.float32(pos_bound)),
                                   rot_bound=float(np.float32(rot_bound)))
        self.terminate_on_failure = bool(terminate_on_failure)
        lo, hi = self.stepper.layout.bounds(limits=self.stepper.rig.limits)
        self.observation_space: spaces.Box = spaces.Box(
            lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)
        b = self.stepper.action_bounds.reshape(-1).astype(np.float32)
        self.action_space: spaces.Box = spaces.Box(-b, b, dtype=np.float32)
        self._over = True
        self.last_evaluation: Evaluation | None = None
        self.last_rollout: Rollout | None = None

    # ------------------------------------------------------------------ API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode (the dynamics are deterministic: ``seed`` only seeds ``np_random``).

        Parameters
        ----------
        seed : int, optional
        options : dict, optional
            ``initial_pos`` (A, 3) m and ``initial_quat`` (A, 4), world frame:
            the initial commanded TCP poses (default: the rig's ``q_init`` poses).

        Returns
        -------
        obs : ndarray, shape (obs_dim,), float32
        info : dict
            ``step`` (0) and ``phase`` (0.0).
        """
        super().reset(seed=seed)
        if options is not None and not isinstance(options, dict):
            raise InvalidInputError(f"options must be a dict, got {type(options).__name__}")
        options = dict(options or {})
        A = self.stepper.n_arms
        init = {}
        for key, n in (("initial_pos", 3), ("initial_quat", 4)):
            v = options.pop(key, None)
            if v is not None:
                try:
                    v = np.asarray(v, dtype=float)
                except (TypeError, ValueError):
                    raise InvalidInputError(f"reset option {key} must be numeric") from None
                if v.shape != (A, n):
                    raise InvalidInputError(
                        f"reset option {key} must have shape ({A}, {n}), got {v.shape}"
                    )
            init[key] = v
        if options:
            raise InvalidInputError(
                f"unknown reset options {sorted(options)}; valid: initial_pos, initial_quat"
            )
        obs = self.stepper.reset(1, init["initial_pos"], init["initial_quat"])
        self._over = False
        self.last_evaluation = None
        self.last_rollout = None
        return self._obs(obs), {"step": 0, "phase": 0.0}

    def step(
        self, action: Any
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """One control step: pose increments ``(6 A,)`` (see the module docstring).

        Returns
        -------
        obs : ndarray, shape (obs_dim,), float32
        reward : float
            0 except at the episode's end (the task reward of its rollout).
        terminated, truncated : bool
        info : dict
        """
        if self._over:
            raise InvalidInputError("the episode is over; call reset()")
        A = self.stepper.n_arms
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInputError(f"action must be numeric, got {type(action).__name__}") from None
        if a.shape not in ((6 * A,), (A, 6)):
            raise InvalidInputError(f"action must have shape ({6 * A},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InvalidInputError("action contains NaN or inf")
        obs, sinfo = self.stepper.step(a.reshape(1, A, 6))
        g = self.stepper.step_index
        info: dict[str, Any] = {
            "step": g,
            "phase": float(self.stepper.time[g] / self.task.duration),
            "ik_ok": bool(sinfo["ik_ok"][0]),
            "clipped": bool(sinfo["clipped"][0]),
        }
        failed = bool(self.stepper.failed[0])
        terminated = truncated = False
        reward = 0.0
        if failed and self.terminate_on_failure and not self.stepper.done:
            self.stepper.hold_to_end()
            terminated = True
        elif self.stepper.done:
            truncated = not (failed and self.terminate_on_failure)
            terminated = not truncated
        if terminated or truncated:
            ro = self.stepper.rollout()
            ev = evaluate(self.task, ro)
            self.last_evaluation = ev
            reward = float(ev.rewards[0])
            info.update(
                reward=reward, metrics=ev.sample(0), success=bool(ev.success[0]),
                failed=bool(ro.failed[0]), failure=ro.failure[0],
            )
            self.last_rollout = ro
            self._over = True
        return self._obs(obs), reward, terminated, truncated, info

    def _obs(self, obs: NDArray[np.float64]) -> NDArray[np.float32]:
        o = obs[0].astype(np.float32)
        # float32 rounding of unit quaternions can exceed 1 by an ulp
        return np.clip(o, self.observation_space.low, self.observation_space.high)


class DualArmAssembly(DualArmTaskEnv):
    """The dual-arm assembly task (section 4.1.2) as a step-based environment."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("assembly", **kwargs)


class DualArmGrasp(DualArmTaskEnv):
    """The dual-arm grasping task (section 4.1.1) as a step-based environment."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("grasp", **kwargs)


# --------------------------------------------------------------------------- episodic


class EpisodicProMPEnv(gym.Env):
    """The paper's episodic formulation: one action = one ProMP weight vector.

    The skill (task, demonstrations, ProMP, backend) is built by
    :func:`dereps.learn.build_skill` from a :class:`~dereps.learn.LearnConfig`
    with the given ``task``, ``backend``, ``seed``, ``n_basis`` and
    ``n_demos``, so the demonstrations and ProMP are those of a REPS run
    with the same settings.

    Spaces
    ------
    action
        ``Box(float64, (D,))``, ``D = promp.dim`` (420 on the built-in
        tasks): the ProMP weights.  Bounds: the demonstrations' weight mean
        ``+- bound_sigmas`` times its standard deviation (floored at
        ``std_floor``); actions are clipped to them.
    observation
        ``Box(0, 1, (1,), float32)``: no context -- 0 before the rollout,
        1 after it.

    One step executes the weights through :meth:`dereps.skill.Skill.evaluate`
    (one rollout on the backend); ``reward`` is the task reward,
    ``terminated=True``, ``truncated=False``; ``info`` has ``metrics``,
    ``success``, ``failed`` and ``failure``; the rollout is kept as
    :attr:`last_rollout`.

    Attributes
    ----------
    skill : dereps.skill.Skill
    demo_promp : dereps.promp.ProMP
    prior : dereps.search.Gaussian
        The demonstrations' weight distribution (the REPS prior).
    demos : tuple of Demonstration
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        task: str | TaskSpec = "assembly",
        backend: str = "kinematic",
        *,
        seed: int = 0,
        n_basis: int = 30,
        n_demos: int | None = None,
        demos: Any = None,
        bound_sigmas: float = 10.0,
        std_floor: float = 1e-3,
        render_mode: str | None = None,
    ) -> None:
        from dereps.learn import LearnConfig, build_skill

        super().__init__()
        if render_mode is not None:
            raise ConfigError(f"render_mode {render_mode!r} is not supported (use None)")
        for name, v in (("bound_sigmas", bound_sigmas), ("std_floor", std_floor)):
            if (isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating)
                    or not (np.isfinite(v) and v > 0)):
                raise ConfigError(f"{name} must be a number > 0, got {v!r}")
        self.render_mode = None
        spec = _task(task)
        cfg = LearnConfig(task=spec.name, backend=backend, seed=seed, n_basis=n_basis,
                          n_demos=n_demos, optimizer="reps", revisit=False, expand=False,
                          buffer=False)
        self.skill, self.demo_promp, self.demos, self.prior = build_skill(cfg, demos, task=spec)
        self.task = self.skill.task
        sd = np.maximum(np.sqrt(np.diag(self.prior.cov)), std_floor)
        self.action_space: spaces.Box = spaces.Box(
            self.prior.mean - bound_sigmas * sd, self.prior.mean + bound_sigmas * sd,
            dtype=np.float64)
        self.observation_space: spaces.Box = spaces.Box(0.0, 1.0, (1,), dtype=np.float32)
        self._over = True
        self.last_rollout: Rollout | None = None

    @property
    def dim(self) -> int:
        """Dimension ``D`` of the weight vector."""
        return int(self.prior.mean.size)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            raise InvalidInputError(f"unknown reset options {sorted(options)}; there are none")
        self._over = False
        return np.zeros(1, np.float32), {}

    def step(
        self, action: Any
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if self._over:
            raise InvalidInputError("the episode is over; call reset()")
        try:
            w = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInputError(f"action must be numeric, got {type(action).__name__}") from None
        if w.shape != (self.dim,):
            raise InvalidInputError(f"action must have shape ({self.dim},), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise InvalidInputError("action contains NaN or inf")
        w = np.clip(w, self.action_space.low, self.action_space.high)
        ev, ro = self.skill.evaluate(w[None])
        self._over = True
        self.last_rollout = ro
        info = {
            "metrics": ev.sample(0), "success": bool(ev.success[0]),
            "failed": bool(ro.failed[0]), "failure": ro.failure[0],
        }
        return np.ones(1, np.float32), float(ev.rewards[0]), True, False, info


register_envs()
