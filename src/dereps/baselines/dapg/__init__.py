"""DAPG: Demo Augmented Policy Gradient (Rajeswaran et al., RSS 2018), the paper's baseline.

A numpy re-implementation of the released code (``aravindr93/mjrl``:
``algos/dapg.py``, ``algos/npg_cg.py``, ``algos/batch_reinforce.py``,
``algos/behavior_cloning.py``, ``policies/gaussian_mlp.py``,
``baselines/mlp_baseline.py``, ``utils/process_samples.py``,
``utils/cg_solve.py``; job script and ``dapg.txt`` config of
``aravindr93/hand_dapg``) on the step-based tasks of
:mod:`dereps.sim.stepper`.

Hyperparameters (defaults of :class:`DAPGConfig` and :func:`run_dapg`)
----------------------------------------------------------------------
=============================  ====================  ===========================================
parameter                      value                 source
=============================  ====================  ===========================================
policy                         MLP (32, 32), tanh    hand_dapg ``dapg.txt`` ``policy_size``
last-layer init scale          0.01                  mjrl ``gaussian_mlp.MLP``
log-std                        state-independent,    mjrl (``min_log_std``, ``max_log_std``);
                               clamp [-3, 1]         initialised to log(std of demo actions)
BC epochs / batch / lr         5 / 32 / 1e-3 (Adam)  ``dapg.txt`` ``bc_*``
episodes per update K          100                   as REPS (``dapg.txt`` uses 200 trajectories)
normalised NPG step delta      0.05                  ``dapg.txt`` ``rl_step_size``; realised mean
                                                     KL per update ~ delta / 2 = 0.025
CG iterations / damping        10 / 1e-4             mjrl ``FIM_invert_args``
gamma / GAE lambda             0.995 / 0.97          ``dapg.txt`` ``rl_gamma``, ``rl_gae``
lam_0 / lam_1                  1e-2 / 0.95           ``dapg.txt``: demo weight lam_0 lam_1^k
value function                 MLP (128, 128) ReLU   mjrl ``MLPBaseline``; ``dapg.txt`` ``vf_*``
vf epochs / batch / lr / wd    2 / 64 / 1e-3 / 1e-3  ``dapg.txt``; ``reg_coef`` of the job script
action units                   [-1, 1]^{6A}          env bounds 0.05 m, 0.25 rad per step
=============================  ====================  ===========================================

What runs
---------
Policy
    Gaussian MLP (:class:`GaussianMLPPolicy`): mean ``mu(s) = out_scale *
    f((s - in_shift) / (in_scale + 1e-8)) + out_shift`` with ``f`` a (32, 32)
    tanh MLP whose last layer is initialised scaled by 0.01 (torch
    ``nn.Linear`` init otherwise); state-independent ``log_std``, clamped to
    ``[-3, 1]`` after every update.  The policy acts in *normalised action
    units*: the env action (pose increment, m | rad per step) divided by the
    stepper's bounds (0.05 m, 0.25 rad), i.e. the Box ``[-1, 1]^{6A}``.
Behaviour cloning (hand_dapg job script)
    ``in_shift, in_scale`` = mean/std of the demonstration states,
    ``out_shift, out_scale`` = mean/std of the demonstration actions,
    ``log_std = log(out_scale)`` (``set_variance_with_data``, then clamped),
    then ``bc_epochs`` (5) epochs of ``int(n / 32)`` minibatches of 32
    state-action pairs drawn with replacement, MSE of the mean action, Adam
    (lr 1e-3) on the network weights.
Rollouts
    ``n_episodes`` (= K = 100, as REPS) episodes per update, sampled in one
    vectorised :class:`~dereps.sim.stepper.TaskStepper` batch from the
    rig's initial pose.  Reward: sparse, the task reward at the last step.
    Failed episodes (IK failure) get the batch's lowest reward
    (:func:`dereps.tasks.reward.evaluate`).
Advantages
    GAE (gamma 0.995, lambda 0.97) with the value baseline fitted at the
    previous update, then whitened ``(A - mean) / (std + 1e-6)``.
Value function
    mjrl's ``MLPBaseline`` as the hand_dapg job script configures it:
    features ``[clip(s, -10, 10) / 10, t/1000, (t/1000)^2, (t/1000)^3,
    (t/1000)^4]`` (t the step index), a (128, 128) ReLU MLP, Adam lr 1e-3
    with weight decay 1e-3, 2 epochs of minibatches of 64 (``int(n/64) - 1``
    per epoch, random permutation), fitted to the discounted returns *after*
    the policy update (so update ``k`` uses the baseline of update ``k-1``;
    the first uses the untrained network).  ``baseline="linear"`` selects
    mjrl's ``LinearBaseline`` (ridge regression on ``[clip(s), t, t^2, t^3,
    1]``) instead.
DAPG gradient (``DAPG.train_from_paths``)
    ``all_adv = 1e-2 [A / (std A + 1e-8), lam_0 lam_1^k 1_demo]`` over the
    rollout and demonstration state-action pairs, ``g = (n_all / n_rollout)
    mean_all(all_adv grad log pi)``, ``k`` the update index (0 first).
    The demonstration weight is the *constant* ``lam_0 lam_1^k`` of the
    released code (lam_0 = 1e-2, lam_1 = 0.95): it is not multiplied by the
    batch's largest advantage as Eq. 8 of the DAPG paper writes
    (``w = lam_0 lam_1^k max A``); ``demo_weight="max_advantage"`` does that
    instead (with the largest whitened advantage).
Natural gradient
    ``F x = g`` by conjugate gradient (mjrl's ``cg_solve``: 10 iterations
    from ``x_0 = g``, residual tolerance 1e-10) with ``F v = H_KL v + 1e-4 v``,
    ``H_KL`` the Hessian of the mean KL on the rollout samples, exact for a
    Gaussian: ``mean_s J_s^T diag(sigma^-2) J_s`` for the network weights and
    2 per ``log_std`` entry (Jacobian-vector products by forward mode, no
    double backprop); step ``theta += alpha x`` with ``alpha =
    sqrt(delta / (g . x))``, ``delta`` = the normalised step size 0.05.

Deviations from the released code
---------------------------------
* Input scaling is floored: ``in_scale = max(std, obs_scale_floor)``
  (1e-2); the released code divides by ``std + 1e-8``, which blows up
  features that are constant in the demonstrations (attached flags of
  arms that never grasp, the object quaternions' w) to 1e8 per unit of
  deviation.  ``out_scale`` is floored at 1e-3, for the same reason on the
  action side.
* GAE bootstraps the value after the last step with 0 (the episode end is
  terminal: the phase is observed); mjrl bootstraps non-terminated paths
  with the last baseline value.
* float64 numpy instead of float32 torch; the random streams differ from torch's.

Everything random comes from one ``numpy.random.Generator`` (policy and
baseline initialisation, BC minibatches, exploration noise, baseline
minibatches): same seed, same numbers.  :meth:`DAPG.get_state` /
:meth:`DAPG.set_state` checkpoint the whole agent (policy, baseline with
its Adam moments, update counter, RNG state) as numeric arrays; a resumed
run reproduces the uninterrupted one bitwise.
"""

from dereps.baselines.dapg.agent import DAPG, cg_solve, demo_state_actions, gae
from dereps.baselines.dapg.config import DAPGConfig
from dereps.baselines.dapg.policy import GaussianMLPPolicy
from dereps.baselines.dapg.run import DAPGResult, run_dapg
from dereps.baselines.dapg.value import LinearBaseline, MLPBaseline

__all__ = [
    "DAPGConfig",
    "DAPG",
    "DAPGResult",
    "GaussianMLPPolicy",
    "MLPBaseline",
    "LinearBaseline",
    "cg_solve",
    "gae",
    "demo_state_actions",
    "run_dapg",
]
