"""Simulation: the Rollout record, the backends and the step-based stepper.

:mod:`dereps.sim.rollout` (the command and rollout records),
:mod:`dereps.sim.command` (the command check every backend runs),
:mod:`dereps.sim.kinematic` and :mod:`dereps.sim.mujoco` (the backends),
:mod:`dereps.sim.backend` (their protocol and registry) and
:mod:`dereps.sim.stepper` (one control step at a time on the kinematic
model).  Nothing here imports a task, the search or the learning loop.
"""
