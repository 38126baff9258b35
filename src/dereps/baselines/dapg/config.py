"""Hyper-parameters of the DAPG baseline (see :mod:`dereps.baselines.dapg`)."""

from __future__ import annotations

from dataclasses import dataclass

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
        Clamp of the policy's log standard deviation (normalised action units).
    bc_epochs, bc_batch, bc_lr : int, int, float
        Behaviour cloning: 5 epochs, minibatch 32, Adam 1e-3.
    gamma, gae_lambda : float
        0.995, 0.97.
    step_size : float
        Normalised NPG step size ``delta`` (0.05; ``alpha = sqrt(delta / g.F^-1 g)``).
    cg_iters, cg_damping : int, float
        10, 1e-4.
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
    min_log_std: float = -3.0
    max_log_std: float = 1.0
    bc_epochs: int = 5
    bc_batch: int = 32
    bc_lr: float = 1e-3
    gamma: float = 0.995
    gae_lambda: float = 0.97
    step_size: float = 0.05
    cg_iters: int = 10
    cg_damping: float = 1e-4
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

    def __post_init__(self) -> None:
        if self.demo_weight not in ("constant", "max_advantage"):
            raise ConfigError(
                f"demo_weight must be 'constant' or 'max_advantage', got {self.demo_weight!r}"
            )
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
