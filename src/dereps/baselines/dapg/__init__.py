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
policy input                   phase + 30 Gaussian   ours (``policy_input``, ``phase_basis``);
                               basis functions       mjrl: the env observation (``"state"``)
last-layer init scale          0.01                  mjrl ``gaussian_mlp.MLP``
log-std                        state-independent,    mjrl; initialised to log of the
                               clamp [-8, 1]         demonstrations' per-step spread (ours;
                                                     mjrl: log of the spread of all actions,
                                                     clamp at -3)
BC epochs / batch / lr         50 / 32 / 1e-3 (Adam) ``dapg.txt`` ``bc_*`` (5 epochs there)
episode start                  demonstrations' mean  ours (``start``); mjrl: the env's reset
                               first pose
reward                         shaped per step       ours (``reward``, :mod:`.reward`), as the
                               (w_d = 10 1/m)        hand_dapg envs' dense terms
episodes per update K          200                   ``dapg.txt`` ``rl_num_traj``
normalised NPG step delta      0.05                  ``dapg.txt`` ``rl_step_size``; mean KL
                                                     model per update delta / 2 = 0.025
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
    Gaussian MLP (:class:`GaussianMLPPolicy`): mean ``mu(x) = out_scale *
    f((x - in_shift) / (in_scale + 1e-8)) + out_shift`` with ``f`` a (32, 32)
    tanh MLP whose last layer is initialised scaled by 0.01 (torch
    ``nn.Linear`` init otherwise); state-independent ``log_std``, clamped to
    ``[min_log_std, max_log_std]`` after every update.  Its input ``x`` is
    :meth:`DAPG.policy_input` of the observation: by default the phase ``z``
    and 30 Gaussian basis functions of it (the ProMP's basis,
    :class:`dereps.promp.GaussianBasis`), i.e. a time-indexed policy;
    ``policy_input="state"`` gives it the whole observation (as mjrl's
    policy sees its env's), ``phase_basis=0`` drops the basis.  The policy
    acts in *normalised action units*: the env action (pose increment,
    m | rad per step) divided by the stepper's bounds (0.05 m, 0.25 rad),
    i.e. the Box ``[-1, 1]^{6A}``.
Behaviour cloning (hand_dapg job script)
    ``in_shift, in_scale`` = mean/std of the demonstration inputs,
    ``out_shift, out_scale`` = mean/std of the demonstration actions,
    then ``bc_epochs`` (50) epochs of ``int(n / 32)`` minibatches of 32
    state-action pairs drawn with replacement, MSE of the mean action, Adam
    (lr 1e-3) on the network weights.  The demonstrations' state-action
    pairs come from replaying their actions in the stepper, each from its
    own first pose (:func:`demo_state_actions`).
Exploration
    ``log_std = log(s)``, then clamped, with ``s`` the demonstrations'
    spread around their per-step mean action, pooled over the steps
    (:func:`~dereps.baselines.dapg.agent.per_step_action_std`:
    ``sqrt(mean_t var_m a_m(t))``): how much the demonstrations differ at
    one instant.  The released code's ``set_variance_with_data(out_scale)``
    (``log_std_init="all"``) takes the spread of all demonstration actions,
    which also counts how the mean action changes along the skill; on
    per-step pose increments that noise is a random walk several times the
    demonstrations' own spread.
Rollouts
    ``n_episodes`` (K = 200, ``rl_num_traj`` of ``dapg.txt``) episodes per
    update, sampled in one vectorised
    :class:`~dereps.sim.stepper.TaskStepper` batch from the
    demonstrations' mean first pose (``start="demos"``: positions averaged,
    quaternions sign-aligned, averaged and normalised; where the ProMP-based
    methods' commands start) or the rig's initial pose (``start="rig"``).
    Failed episodes (IK failure) get the batch's lowest task reward
    (:func:`dereps.tasks.reward.evaluate`).
Reward
    ``reward="shaped"`` (default), :func:`dereps.baselines.dapg.reward.shaped_rewards`:
    ``r_g = -w_d sum_a |x_a(t_{g+1}) - x*_a(t_{g+1})|`` at every step, the
    distance (m) of each gripper to its next key target (grip point, then
    docking point; nothing after its last one), ``w_d = dense_weight``
    (10 1/m), plus the task reward at the last step.  ``reward="terminal"``:
    the task reward at the last step only.  Either way the mean-action
    test episode, its success and the ``sample_return_*`` diagnostics are
    the task reward; ``sample_step_return_mean`` is the shaped return.
Advantages
    GAE (gamma 0.995, lambda 0.97) with the value baseline fitted at the
    previous update, then whitened ``(A - mean) / (std + 1e-6)``.
Value function
    mjrl's ``MLPBaseline`` as the hand_dapg job script configures it:
    features ``[clip(s, -10, 10) / 10, t/1000, (t/1000)^2, (t/1000)^3,
    (t/1000)^4]`` (``s`` the whole observation, t the step index), a
    (128, 128) ReLU MLP, Adam lr 1e-3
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
    With the demonstrations' small per-step spread ``F`` is badly
    conditioned and 10 CG iterations do not converge; then ``x.F x > g.x``
    and the step's KL exceeds ``delta / 2`` (as it would in mjrl with this
    std).  ``step_normalisation="fisher"`` scales by ``x.F x`` instead
    (``alpha = sqrt(delta / x.F x)``, TRPO's), which holds the KL model at
    ``delta / 2``; the default is mjrl's.

Deviations from the released code
---------------------------------
Each is a switch of :class:`DAPGConfig`; the released code's choice is kept
as an option (``docs/results/dapg.md`` measures them).

* The policy sees the phase, not the state (``policy_input="phase"``;
  ``"state"`` is mjrl's).  The demonstrations show no corrections: each
  keeps its own offset from the others throughout, so a policy of the
  whole state fits which demonstration it is in (its behaviour-cloning
  loss falls below the demonstrations' per-step spread, the floor of any
  time-indexed mean) and drifts off them once it runs on its own states; a
  policy of the phase reproduces their mean.  hand_dapg's demonstrations
  vary the object's position, so there the state is informative.
* The phase's basis functions in the input (``phase_basis``): a (32, 32)
  tanh network of the bare phase does not fit the demonstrations' mean
  action sharply enough in the epochs cloning has.
* 50 behaviour-cloning epochs (``dapg.txt``: 5): with 5 the cloned mean is
  too far from the demonstrations for the start to pick the parts up.
* Episodes start at the demonstrations' mean first pose
  (``start="demos"``): the demonstrations start away from the rig's
  initial pose (``start="rig"``), and the time-indexed increments carry
  that offset to the grip, where it adds to the demonstrations' own grip
  error and the parts are missed.  hand_dapg's demonstrations start at its
  env's reset pose.
* The log-std starts at the demonstrations' per-step spread
  (``log_std_init="per_step"``; ``"all"``: ``set_variance_with_data``) and
  is clamped at ``min_log_std = -8`` (mjrl: -3).  mjrl's -3 is relative to
  its hand actuators' whole range; the stepper's action box is set far
  above the demonstrations' per-step increments, so -3 would replace the
  demonstrations' spread by a larger one.
* The per-step reward is ours (:mod:`dereps.baselines.dapg.reward`), made
  after the hand_dapg envs' dense reaching terms; the tasks define only
  the episode's reward.
* Input scaling is floored: ``in_scale = max(std, obs_scale_floor)``
  (1e-2); the released code divides by ``std + 1e-8``, which blows up
  features that are constant in the demonstrations (attached flags of
  arms that never grasp, the object quaternions' w) to 1e8 per unit of
  deviation.  ``out_scale`` is floored at 1e-3, for the same reason on the
  action side.
* GAE bootstraps the value after the last step with 0 (the episode end is
  terminal: the phase is observed); mjrl bootstraps non-terminated paths
  with the last baseline value.
* Actions are pose increments of the stepper; hand_dapg's are absolute
  actuator targets, so there the exploration noise of a step does not add
  up over the episode.
* float64 numpy instead of float32 torch; the random streams differ from torch's.

Everything random comes from one ``numpy.random.Generator`` (policy and
baseline initialisation, BC minibatches, exploration noise, baseline
minibatches): same seed, same numbers.  :meth:`DAPG.get_state` /
:meth:`DAPG.set_state` checkpoint the whole agent (policy, baseline with
its Adam moments, update counter, RNG state) as numeric arrays; a resumed
run reproduces the uninterrupted one bitwise.
"""

from dereps.baselines.dapg.agent import (
    DAPG,
    cg_solve,
    demo_state_actions,
    gae,
    per_step_action_std,
)
from dereps.baselines.dapg.config import DAPGConfig
from dereps.baselines.dapg.policy import GaussianMLPPolicy
from dereps.baselines.dapg.reward import shaped_rewards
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
    "per_step_action_std",
    "shaped_rewards",
    "run_dapg",
]
