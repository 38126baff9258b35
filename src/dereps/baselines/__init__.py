"""Step-based baselines of the paper that are not ask/tell optimisers over weight vectors.

They run on a task (the step-based stepper of :mod:`dereps.sim.stepper`),
so they live above :mod:`dereps.skill` and the learning loop, while the
optimisers of :mod:`dereps.search` stay below every task and simulator.
"""
