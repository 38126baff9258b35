"""Tasks: specifications (TOML), rewards, metrics and success.

:mod:`dereps.tasks.spec` (task files) and :mod:`dereps.tasks.reward`
(rewards, metrics, success).  A task is data plus pure functions of a
:class:`~dereps.sim.rollout.Rollout`; the step-based stepper lives in
:mod:`dereps.sim.stepper` and the Gymnasium environments in
:mod:`dereps.envs` (the old module paths ``dereps.tasks.stepper`` and
``dereps.tasks.envs`` still work, with a DeprecationWarning).  Nothing is
imported here.
"""
