"""Hyper-parameters of the DAPG baseline (see :mod:`dereps.baselines.dapg`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dereps.errors import ConfigError

__all__ = ["DAPGConfig"]


@dataclass(frozen=True)
class DAPGConfig:
    """Hyper-parameters of DAPG (defaults: the released hand_dapg ``dapg.txt`` and mjrl).

    Attributes
    ----------
    hidden : tuple of int
        Policy hidden layers (32, 32), tanh.
    min_log_std, max_log_std : float
        Clamp of the policy's log standard deviation (normalised action
        units): [-8, 1].  mjrl clamps at -3 in its hand tasks' action box
        (the actuators' whole range); the stepper's box is set far above the
        demonstrations' per-step increments, so a clamp at -3 would replace
        the demonstrations' own spread by a larger one (see
        :mod:`dereps.baselines.dapg`, "Deviations").
    log_std_init : str
        ``"per_step"`` (default): log of the demonstrations' spread around
        their per-step mean action (pooled over the steps,
        :func:`~dereps.baselines.dapg.agent.per_step_action_std`);
        ``"all"``: log of the spread of all demonstration actions
        (``out_scale``, the released code's ``set_variance_with_data``).
    policy_input : str
        What the policy's mean sees (:meth:`DAPG.policy_input`):
        ``"phase"`` (default), the phase and its basis functions (a
        time-indexed policy); ``"state"``, the whole observation (as mjrl's
        policy) and the basis functions.  See :mod:`dereps.baselines.dapg`,
        "Deviations", for why the default is the phase.
    phase_basis : int
        Gaussian basis functions of the phase in the policy's input (30, as
        the ProMP's; 0: none).
    start : str
        Where episodes start: ``"demos"`` (default), the demonstrations'
        mean first pose (where the ProMP-based methods' commands start);
        ``"rig"``, the rig's initial TCP pose.
    bc_epochs, bc_batch, bc_lr : int, int, float
        Behaviour cloning: 50 epochs (the released ``dapg.txt`` has 5;
        see "Deviations"), minibatch 32, Adam 1e-3.
    reward : str
        ``"shaped"`` (default): the dense per-step term plus the task reward
        at the last step (:func:`dereps.baselines.dapg.reward.shaped_rewards`);
        ``"terminal"``: the task reward at the last step only.
    dense_weight : float
        Weight ``w_d`` of the dense term, 1/m (reward per metre of gripper
        distance to its next target and control step).
    gamma, gae_lambda : float
        0.995, 0.97.
    step_size : float
        Normalised NPG step size ``delta`` (0.05; ``alpha = sqrt(delta / g.F^-1 g)``).
    cg_iters, cg_damping : int, float
        10, 1e-4.
    step_normalisation : str
        How the natural-gradient step ``x`` (CG's solution of ``F x = g``) is
        scaled: ``"gx"`` (default, mjrl's NPG) ``alpha = sqrt(delta / g.x)``;
        ``"fisher"`` ``alpha = sqrt(delta / x.F x)`` (TRPO's), whose quadratic
        model of the step's mean KL is ``delta / 2`` even when CG has not
        converged (the two agree when it has).
    lam_0, lam_1 : float
        Demonstration weight ``lam_0 lam_1^k`` (1e-2, 0.95); ``lam_0 = 0``
        turns the demonstration term off (BC + NPG fine-tuning).
    demo_weight : str
        ``"constant"`` (the released code) or ``"max_advantage"`` (the paper's
        Eq. 8: times the largest whitened advantage of the batch).
    baseline : str
        ``"mlp"`` (released: mjrl ``MLPBaseline``) or ``"linear"``.
    vf_hidden, vf_epochs, vf_batch, vf_lr, vf_reg : tuple, int, int, float, float
        MLP baseline: (128, 128) ReLU, 2 epochs, minibatch 64, Adam 1e-3,
        weight decay 1e-3.
    obs_scale_floor, act_scale_floor : float
        Floors of the input/output scalings (see :mod:`dereps.baselines.dapg`, "Deviations").
    """

    hidden: tuple[int, ...] = (32, 32)
    min_log_std: float = -8.0
    max_log_std: float = 1.0
    log_std_init: str = "per_step"
    start: str = "demos"
    policy_input: str = "phase"
    phase_basis: int = 30
    bc_epochs: int = 50
    bc_batch: int = 32
    bc_lr: float = 1e-3
    gamma: float = 0.995
    gae_lambda: float = 0.97
    step_size: float = 0.05
    cg_iters: int = 10
    cg_damping: float = 1e-4
    step_normalisation: str = "gx"
    lam_0: float = 1e-2
    lam_1: float = 0.95
    demo_weight: str = "constant"
    baseline: str = "mlp"
    vf_hidden: tuple[int, ...] = (128, 128)
    vf_epochs: int = 2
    vf_batch: int = 64
    vf_lr: float = 1e-3
    vf_reg: float = 1e-3
    obs_scale_floor: float = 1e-2
    act_scale_floor: float = 1e-3
    reward: str = "shaped"
    dense_weight: float = 10.0

    def __post_init__(self) -> None:
        if self.demo_weight not in ("constant", "max_advantage"):
            raise ConfigError(
                f"demo_weight must be 'constant' or 'max_advantage', got {self.demo_weight!r}"
            )
        for name, value, valid in (("log_std_init", self.log_std_init, ("per_step", "all")),
                                   ("start", self.start, ("demos", "rig")),
                                   ("policy_input", self.policy_input, ("phase", "state")),
                                   ("step_normalisation", self.step_normalisation,
                                    ("gx", "fisher")),
                                   ("reward", self.reward, ("shaped", "terminal"))):
            if value not in valid:
                raise ConfigError(
                    f"{name} must be one of {', '.join(map(repr, valid))}, got {value!r}")
        if (isinstance(self.phase_basis, bool) or not isinstance(self.phase_basis, int)
                or self.phase_basis < 0 or self.phase_basis == 1):
            raise ConfigError(f"phase_basis must be 0 or an integer >= 2, got {self.phase_basis!r}")
        if (not isinstance(self.dense_weight, int | float) or isinstance(self.dense_weight, bool)
                or not (np.isfinite(self.dense_weight) and self.dense_weight >= 0)):
            raise ConfigError(f"dense_weight must be finite and >= 0, got {self.dense_weight!r}")
        if self.baseline not in ("mlp", "linear"):
            raise ConfigError(f"baseline must be 'mlp' or 'linear', got {self.baseline!r}")
        if not (0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1):
            raise ConfigError("gamma must be in (0, 1] and gae_lambda in [0, 1]")
        if not self.step_size > 0 or self.cg_iters < 1 or self.cg_damping < 0:
            raise ConfigError("step_size > 0, cg_iters >= 1 and cg_damping >= 0 are required")
        if self.lam_0 < 0 or not 0 <= self.lam_1 <= 1:
            raise ConfigError("lam_0 >= 0 and lam_1 in [0, 1] are required")
        if self.min_log_std > self.max_log_std:
            raise ConfigError("min_log_std must be <= max_log_std")
        if self.bc_epochs < 0 or self.bc_batch < 1 or self.vf_batch < 1 or self.vf_epochs < 0:
            raise ConfigError("epochs must be >= 0 and batch sizes >= 1")
