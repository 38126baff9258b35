"""The DAPG agent: behaviour cloning, episodes on the stepper, the DAPG natural-gradient update.

See :mod:`dereps.baselines.dapg` for the method, its hyper-parameters and
the deviations from the released code.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.baselines.dapg.config import DAPGConfig
from dereps.baselines.dapg.mlp import Adam
from dereps.baselines.dapg.policy import GaussianMLPPolicy
from dereps.baselines.dapg.reward import shaped_rewards, terminal_rewards
from dereps.baselines.dapg.value import LinearBaseline, MLPBaseline
from dereps.errors import ConfigError, InvalidInputError
from dereps.promp import GaussianBasis
from dereps.rotations import quat_align, quat_normalize
from dereps.sim.stepper import TaskStepper, demo_poses_on_grid, pose_increments
from dereps.tasks.reward import Evaluation, evaluate
from dereps.tasks.spec import TaskSpec

__all__ = ["DAPG", "cg_solve", "gae", "demo_state_actions", "per_step_action_std"]


def cg_solve(
    f_Ax: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    b: NDArray[np.float64],
    x0: NDArray[np.float64] | None = None,
    iters: int = 10,
    residual_tol: float = 1e-10,
) -> NDArray[np.float64]:
    """Conjugate gradient for ``A x = b``, ``A`` symmetric positive definite (mjrl's ``cg_solve``).

    At most ``iters`` iterations from ``x0`` (default 0); stops early when
    ``|r|^2 < residual_tol``.
    """
    x = np.zeros_like(b) if x0 is None else np.array(x0, dtype=float)
    r = b - f_Ax(x)
    p = r.copy()
    rdotr = float(r @ r)
    for _ in range(int(iters)):
        if rdotr < residual_tol:
            break
        Ap = f_Ax(p)
        alpha = rdotr / float(p @ Ap)
        x = x + alpha * p
        r = r - alpha * Ap
        new = float(r @ r)
        p = r + (new / rdotr) * p
        rdotr = new
    return x


def gae(
    rewards: NDArray[np.float64], values: NDArray[np.float64], gamma: float, lam: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Generalised advantage estimates and discounted returns of fixed-length episodes.

    Parameters
    ----------
    rewards, values : ndarray, shape (N, T)
        Rewards and baseline values of each step; the value after the last
        step is 0 (terminal).

    Returns
    -------
    advantages, returns : ndarray, shape (N, T)
    """
    N, T = rewards.shape
    v_next = np.concatenate([values[:, 1:], np.zeros((N, 1))], axis=1)
    delta = rewards + gamma * v_next - values
    adv = np.empty_like(delta)
    ret = np.empty_like(delta)
    a = np.zeros(N)
    g = np.zeros(N)
    for t in range(T - 1, -1, -1):
        a = delta[:, t] + gamma * lam * a
        g = rewards[:, t] + gamma * g
        adv[:, t] = a
        ret[:, t] = g
    return adv, ret


def demo_state_actions(
    stepper: TaskStepper, demos: Sequence[Any]
) -> tuple[NDArray[np.float64], NDArray[np.float64], Any]:
    """States and actions of the demonstrations, run through the stepper.

    The demonstrations are resampled to the task grid
    (:func:`dereps.sim.stepper.demo_poses_on_grid`), each episode starts at
    its demonstration's first pose, and the actions are the pose increments
    between consecutive grid poses (clipped to the bounds).

    Returns
    -------
    obs : ndarray, shape (M, T, obs_dim)
        State before each action (``T = G - 1``).
    act : ndarray, shape (M, T, 6 A)
        Actions in env units (m, rad per step).
    rollout : Rollout
        The executed demonstrations.
    """
    P, Q = demo_poses_on_grid(stepper.task, demos)
    inc = np.clip(pose_increments(P, Q), -stepper.action_bounds, stepper.action_bounds)
    M, T = inc.shape[0], inc.shape[1]
    obs = np.empty((M, T, stepper.layout.size))
    obs[:, 0] = stepper.reset(M, P[:, 0], Q[:, 0])
    for g in range(T):
        o, _ = stepper.step(inc[:, g])
        if g + 1 < T:
            obs[:, g + 1] = o
    return obs, inc.reshape(M, T, -1), stepper.rollout()


def per_step_action_std(act: ArrayLike) -> NDArray[np.float64]:
    """The demonstrations' spread around their per-step mean action, pooled over the steps.

    Parameters
    ----------
    act : array_like, shape (M, T, n_act)
        The actions of ``M >= 2`` demonstrations on the same grid of ``T``
        control steps (any units; the result has the same).

    Returns
    -------
    ndarray, shape (n_act,)
        ``sqrt(mean_t var_m(act[m, t]))``: the root of the variance across
        the demonstrations at each step (``ddof = 0``, as ``numpy.std``),
        averaged over the steps.  This is how much the demonstrations
        themselves vary at one instant of the skill; the spread of all
        actions over time (``act.reshape(-1, n_act).std(0)``) adds the
        variation of the mean action along the skill, which is no
        uncertainty about what to do.
    """
    a = np.asarray(act, dtype=float)
    if a.ndim != 3 or a.shape[0] < 2 or a.shape[1] < 1:
        raise InvalidInputError(
            f"act must have shape (M, T, n_act) with M >= 2 demonstrations, got {a.shape}")
    return np.sqrt(np.mean(np.var(a, axis=0), axis=0))


def _rng_to_array(rng: np.random.Generator) -> NDArray[np.uint64]:
    st = rng.bit_generator.state
    if st["bit_generator"] != "PCG64":
        raise ConfigError(f"only PCG64 generators can be checkpointed, got {st['bit_generator']}")
    s, inc = int(st["state"]["state"]), int(st["state"]["inc"])
    m = (1 << 64) - 1
    return np.array([s >> 64, s & m, inc >> 64, inc & m, st["has_uint32"], st["uinteger"]],
                    dtype=np.uint64)


def _rng_from_array(a: NDArray[np.uint64]) -> np.random.Generator:
    v = [int(x) for x in np.asarray(a, dtype=np.uint64)]
    bg = np.random.PCG64()
    bg.state = {"bit_generator": "PCG64",
                "state": {"state": (v[0] << 64) | v[1], "inc": (v[2] << 64) | v[3]},
                "has_uint32": v[4], "uinteger": v[5]}
    return np.random.Generator(bg)


# --------------------------------------------------------------------------- agent


class DAPG:
    """The DAPG agent on a task (see :mod:`dereps.baselines.dapg`).

    Parameters
    ----------
    task : TaskSpec
    demos : sequence of Demonstration
    config : DAPGConfig
    rng : numpy.random.Generator
        Every random draw of the agent.
    stepper : TaskStepper, optional
        Default: ``TaskStepper(task)`` (kinematic model, default bounds).

    Attributes
    ----------
    policy : GaussianMLPPolicy
    baseline : MLPBaseline or LinearBaseline
    demo_obs, demo_act : ndarray, shape (M T, obs_dim), (M T, 6 A)
        Demonstration state-action pairs (actions in normalised units).
    demo_rollout : Rollout
        The demonstrations replayed in the stepper, each from its own first pose.
    start_pos, start_quat : ndarray, shape (A, 3), (A, 4)
        Where :meth:`run_episodes` starts by default (``config.start``): the
        demonstrations' mean first pose (positions averaged, quaternions
        sign-aligned, averaged and normalised) or the rig's initial TCP pose.
    iteration : int
        Completed policy updates ``k``.
    """

    def __init__(
        self,
        task: TaskSpec,
        demos: Sequence[Any],
        config: DAPGConfig | None = None,
        *,
        rng: np.random.Generator,
        stepper: TaskStepper | None = None,
    ) -> None:
        if not isinstance(task, TaskSpec):
            raise ConfigError(f"task must be a TaskSpec, got {type(task).__name__}")
        if config is not None and not isinstance(config, DAPGConfig):
            raise ConfigError(f"config must be a DAPGConfig, got {type(config).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise ConfigError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if stepper is not None and not isinstance(stepper, TaskStepper):
            raise ConfigError(f"stepper must be a TaskStepper, got {type(stepper).__name__}")
        demos = tuple(demos)
        if len(demos) < 1:
            raise InvalidInputError("DAPG needs at least one demonstration")
        if any(getattr(d, "n_arms", None) != task.n_arms for d in demos):
            raise InvalidInputError(
                f"every demonstration must have {task.n_arms} arms (task {task.name!r})"
            )
        self.task = task
        self.config = config or DAPGConfig()
        self.stepper = stepper or TaskStepper(task)
        self.rng = rng
        self.scale = self.stepper.action_bounds.reshape(-1)  # env units per normalised unit
        obs, act, self.demo_rollout = demo_state_actions(self.stepper, demos)
        self.demo_obs = obs.reshape(-1, obs.shape[-1])
        self.demo_act = act.reshape(-1, act.shape[-1]) / self.scale
        self._demo_act_steps = act / self.scale  # (M, T, 6A)
        c = self.config
        if c.start == "demos":
            p0 = np.asarray(self.demo_rollout.info["command_pos"][:, 0], dtype=float)
            q0 = np.asarray(self.demo_rollout.info["command_quat"][:, 0], dtype=float)
            q0 = quat_align(q0, np.broadcast_to(q0[:1], q0.shape))
            self.start_pos = p0.mean(axis=0)
            self.start_quat = quat_normalize(q0.mean(axis=0))
        else:
            self.start_pos, self.start_quat = (np.asarray(x, dtype=float).copy()
                                               for x in self.stepper.rig.initial_tcp())
        d = self.stepper.layout.size
        self._phase = self.stepper.layout.slices()["phase"].start
        self._basis = GaussianBasis(c.phase_basis) if c.phase_basis > 0 else None
        self.demo_x = self.policy_input(self.demo_obs)
        self.policy = GaussianMLPPolicy(self.demo_x.shape[1], self.scale.size, c.hidden, rng=rng,
                                        min_log_std=c.min_log_std, max_log_std=c.max_log_std)
        self.baseline: MLPBaseline | LinearBaseline = (
            MLPBaseline(d, c, rng) if c.baseline == "mlp" else LinearBaseline(d)
        )
        self.iteration = 0

    # ------------------------------------------------------------------ BC

    def policy_input(self, obs: ArrayLike) -> NDArray[np.float64]:
        """The policy's input of observations (B, obs_dim), by ``config.policy_input``.

        ``"phase"``: ``[z, phi(z)]`` (B, 1 + n_phi), the phase ``z`` (the
        observation's ``phase`` entry) and its ``config.phase_basis``
        Gaussian basis functions (:class:`dereps.promp.GaussianBasis`, the
        ProMP's basis; none when ``phase_basis = 0``).  ``"state"``: ``[obs,
        phi(z)]`` (B, obs_dim + n_phi), the whole observation as mjrl's
        policy sees it, plus the basis.
        """
        o = np.asarray(obs, dtype=float)
        if o.ndim != 2 or o.shape[1] != self.stepper.layout.size:
            raise InvalidInputError(
                f"obs must have shape (B, {self.stepper.layout.size}), got {o.shape}")
        z = o[:, self._phase]
        base = o[:, self._phase : self._phase + 1] if self.config.policy_input == "phase" else o
        if self._basis is None:
            return base.copy()
        return np.concatenate([base, self._basis(z)[0]], axis=1)

    def bc_loss(self) -> float:
        """MSE of the mean action on the demonstration pairs (normalised units)."""
        mu = self.policy.mean_action(self.demo_x)
        return float(np.mean((mu - self.demo_act) ** 2))

    def behavior_clone(self) -> tuple[float, float]:
        """Set the transformations and the std from the demonstrations, then BC (MSE, Adam).

        The log-std is set by ``config.log_std_init``: the log of
        :func:`per_step_action_std` of the demonstrations (``"per_step"``; the
        log of ``out_scale``, as the released code, with one demonstration)
        or of ``out_scale`` (``"all"``), then clamped.

        Returns
        -------
        loss_before, loss_after : float
            :meth:`bc_loss` after setting the transformations and after training.
        """
        c = self.config
        X, Y = self.demo_x, self.demo_act
        self.policy.set_transformations(
            X.mean(axis=0), np.maximum(X.std(axis=0), c.obs_scale_floor),
            Y.mean(axis=0), np.maximum(Y.std(axis=0), c.act_scale_floor),
        )
        theta = self.policy.get_flat()
        if c.log_std_init == "per_step" and self._demo_act_steps.shape[0] >= 2:
            spread = np.maximum(per_step_action_std(self._demo_act_steps), c.act_scale_floor)
        else:
            spread = self.policy.out_scale
        theta[self.policy.net.n_params :] = np.log(spread + 1e-12)
        self.policy.set_flat(theta)  # set_variance_with_data (clamped)
        before = self.bc_loss()
        net = self.policy.net
        opt = Adam(net.n_params, lr=c.bc_lr)
        n = X.shape[0]
        xs = self.policy._x(X)
        for _ in range(c.bc_epochs):
            for _ in range(n // c.bc_batch):
                sel = self.rng.choice(n, size=c.bc_batch)
                cache = net.forward(xs[sel])
                mu = cache.out * self.policy.out_scale + self.policy.out_shift
                dmu = 2.0 * (mu - Y[sel]) / mu.size  # torch MSELoss: mean over all entries
                net.params = opt.step(net.params, net.vjp(cache, dmu * self.policy.out_scale))
        return before, self.bc_loss()

    # ------------------------------------------------------------------ sampling

    def run_episodes(
        self,
        n: int,
        deterministic: bool = False,
        *,
        start_pos: ArrayLike | None = None,
        start_quat: ArrayLike | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], Evaluation, Any]:
        """``n`` episodes of the policy (mean actions if ``deterministic``).

        Parameters
        ----------
        n : int
        deterministic : bool
        start_pos, start_quat : array_like, shape (n|1, A, 3), (n|1, A, 4), optional
            Initial commanded TCP poses (m; w, x, y, z); default
            :attr:`start_pos`, :attr:`start_quat`.  E.g. the demonstrations'
            own first poses, to compare the policy with their replay.

        Returns
        -------
        obs : ndarray, shape (n, T, obs_dim)
        act : ndarray, shape (n, T, 6 A)
            Sampled actions, normalised units (before the stepper's clipping).
        evaluation : Evaluation
        rollout : Rollout
        """
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise InvalidInputError(f"n must be an integer >= 1, got {n!r}")
        st = self.stepper
        T, A = st.horizon, st.n_arms
        obs = np.empty((n, T, st.layout.size))
        act = np.empty((n, T, self.scale.size))
        o = st.reset(n, self.start_pos if start_pos is None else start_pos,
                     self.start_quat if start_quat is None else start_quat)
        for g in range(T):
            obs[:, g] = o
            x = self.policy_input(o)
            a = (self.policy.mean_action(x) if deterministic
                 else self.policy.sample(x, self.rng))
            act[:, g] = a
            o, _ = st.step((a * self.scale).reshape(n, A, 6))
        ro = st.rollout()
        return obs, act, evaluate(self.task, ro), ro

    def step_rewards(self, rollout: Any, evaluation: Evaluation) -> NDArray[np.float64]:
        """Per-step rewards (N, T) of episodes by ``config.reward`` (:mod:`dereps.baselines.dapg.reward`)."""
        if self.config.reward == "shaped":
            return shaped_rewards(self.task, rollout, evaluation.rewards, self.config.dense_weight)
        return terminal_rewards(evaluation.rewards, self.stepper.horizon)

    # ------------------------------------------------------------------ update

    def update(
        self, obs: NDArray[np.float64], act: NDArray[np.float64], final_rewards: ArrayLike,
        step_rewards: ArrayLike | None = None,
    ) -> dict[str, float]:
        """One DAPG update from a batch of episodes (``DAPG.train_step`` of mjrl).

        Parameters
        ----------
        obs, act : ndarray, shape (N, T, obs_dim), (N, T, 6 A)
        final_rewards : array_like, shape (N,)
            Task reward of each episode (the ``sample_return_*`` entries).
        step_rewards : array_like, shape (N, T), optional
            The reward of every step (:meth:`step_rewards`) that the
            advantages use; default: ``final_rewards`` at the last step, 0
            before (the terminal-only reward).

        Returns
        -------
        dict
            ``alpha``, ``kl`` (realised mean KL), ``kl_model`` (its quadratic
            model ``alpha^2 x.F x / 2``), ``surr_improvement``,
            ``demo_weight`` (``lam_0 lam_1^k``, times the largest advantage
            in ``max_advantage`` mode), ``log_std_mean``, ``vf_error_before``,
            ``vf_error_after``, ``sample_return_mean``, ``sample_return_max``,
            ``sample_return_ci95`` (``1.96 std / sqrt(N)`` of the returns),
            ``sample_step_return_mean`` (mean undiscounted sum of the step
            rewards).
        """
        c = self.config
        obs = np.asarray(obs, dtype=float)
        act = np.asarray(act, dtype=float)
        want = (self.stepper.layout.size, self.scale.size)
        if (obs.ndim != 3 or act.ndim != 3 or obs.shape[:2] != act.shape[:2]
                or (obs.shape[2], act.shape[2]) != want or obs.shape[0] < 2):
            raise InvalidInputError(
                f"obs and act must have shapes (N, T, {want[0]}) and (N, T, {want[1]}) with "
                f"N >= 2, got {obs.shape} and {act.shape}"
            )
        if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(act))):
            raise InvalidInputError("obs and act must be finite")
        N, T, d = obs.shape
        R = np.asarray(final_rewards, dtype=float)
        if R.shape != (N,) or not np.all(np.isfinite(R)):
            raise InvalidInputError(f"final_rewards must be finite with shape ({N},)")
        if step_rewards is None:
            rewards = terminal_rewards(R, T)
        else:
            rewards = np.asarray(step_rewards, dtype=float)
            if rewards.shape != (N, T) or not np.all(np.isfinite(rewards)):
                raise InvalidInputError(f"step_rewards must be finite with shape ({N}, {T})")
        values = self.baseline.predict(obs)
        adv, ret = gae(rewards, values, c.gamma, c.gae_lambda)
        O = self.policy_input(obs.reshape(N * T, d))
        Aa = act.reshape(N * T, -1)
        a = adv.reshape(-1)
        a = (a - a.mean()) / (a.std() + 1e-6)  # whitening (process_paths)
        demo_w = 0.0
        if c.lam_0 > 0 and self.demo_obs.shape[0] > 0:
            demo_w = c.lam_0 * c.lam_1**self.iteration
            a_roll = a / (a.std() + 1e-8)
            if c.demo_weight == "max_advantage":
                demo_w *= float(a_roll.max())
            w_roll = 1e-2 * a_roll
            w_demo = np.full(self.demo_obs.shape[0], 1e-2 * demo_w)
            grad = (self.policy.grad_log_likelihood(O, Aa, w_roll)
                    + self.policy.grad_log_likelihood(self.demo_x, self.demo_act, w_demo))
        else:
            grad = self.policy.grad_log_likelihood(O, Aa, a)
        grad /= N * T  # sample_coef * mean over all pairs = sum / n_rollout
        old = self.policy.copy()
        cache, _ = self.policy.forward(O)

        def fvp(v: NDArray[np.float64]) -> NDArray[np.float64]:
            return self.policy.fisher_vector_product(cache, v) + c.cg_damping * v

        x = cg_solve(fvp, grad, x0=grad.copy(), iters=c.cg_iters)
        xFx = float(x @ self.policy.fisher_vector_product(cache, x))
        # mjrl: alpha^2 g.x = delta; "fisher": alpha^2 x.F x = delta (TRPO's), which keeps
        # the quadratic KL model at delta / 2 when CG has not converged
        denom = float(grad @ x) if c.step_normalisation == "gx" else xFx
        alpha = float(np.sqrt(abs(c.step_size / (denom + 1e-20))))
        # the quadratic model of the step's mean KL, 0.5 alpha^2 x.F x (= step_size / 2
        # when CG has converged and the damping is negligible)
        kl_model = 0.5 * alpha**2 * xFx
        ll_old = old.log_likelihood(O, Aa)
        surr_before = float(np.mean(a))  # likelihood ratio 1
        self.policy.set_flat(self.policy.get_flat() + alpha * x)
        surr_after = float(np.mean(np.exp(self.policy.log_likelihood(O, Aa) - ll_old) * a))
        kl = self.policy.mean_kl(O, old)
        self.iteration += 1
        vf_before, vf_after = self.baseline.fit(obs, ret, self.rng)
        return {
            "alpha": alpha, "kl": kl, "kl_model": kl_model,
            "surr_improvement": surr_after - surr_before,
            "demo_weight": demo_w, "log_std_mean": float(self.policy.log_std.mean()),
            "vf_error_before": vf_before, "vf_error_after": vf_after,
            "sample_return_mean": float(R.mean()), "sample_return_max": float(R.max()),
            "sample_return_ci95": float(1.96 * R.std(ddof=1) / np.sqrt(R.size)),
            "sample_step_return_mean": float(rewards.sum(axis=1).mean()),
        }

    # ------------------------------------------------------------------ state

    def get_state(self) -> dict[str, NDArray[Any]]:
        """The whole agent as named numeric arrays (no pickle): resume bitwise with :meth:`set_state`."""
        st: dict[str, NDArray[Any]] = {f"policy.{k}": v for k, v in self.policy.get_state().items()}
        st.update({f"baseline.{k}": v for k, v in self.baseline.get_state().items()})
        st["iteration"] = np.array(self.iteration)
        st["rng"] = _rng_to_array(self.rng)
        return st

    def set_state(self, st: dict[str, NDArray[Any]]) -> None:
        """Restore :meth:`get_state` of an agent of the same task and configuration.

        Raises
        ------
        InvalidInputError
            ``st`` lacks entries of this agent's state or has arrays of other shapes.
        """
        mine = self.get_state()
        if not isinstance(st, dict) or set(mine) - set(st):
            missing = sorted(set(mine) - set(st)) if isinstance(st, dict) else ["(not a dict)"]
            raise InvalidInputError(f"not a DAPG agent state: missing {missing}")
        for k, v in mine.items():
            if np.shape(st[k]) != v.shape:
                raise InvalidInputError(
                    f"state entry {k!r} has shape {np.shape(st[k])}, this agent's {v.shape}"
                )
        self.policy.set_state({k[7:]: v for k, v in st.items() if k.startswith("policy.")})
        self.baseline.set_state({k[9:]: v for k, v in st.items() if k.startswith("baseline.")})
        self.iteration = int(st["iteration"])
        self.rng = _rng_from_array(st["rng"])
