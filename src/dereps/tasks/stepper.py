"""Deprecated: the step-based stepper moved to :mod:`dereps.sim.stepper`.

``from dereps.tasks.stepper import X`` still works and issues a DeprecationWarning.
"""

from dereps.deprecation import moved_to

__getattr__ = moved_to("dereps.tasks.stepper", "dereps.sim.stepper")
