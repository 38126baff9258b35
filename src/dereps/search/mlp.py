"""Deprecated: the numpy MLP of the DAPG baseline moved to :mod:`dereps.baselines.dapg.mlp`.

``from dereps.search.mlp import X`` still works and issues a DeprecationWarning.
"""

from dereps.deprecation import moved_to

__getattr__ = moved_to("dereps.search.mlp", "dereps.baselines.dapg.mlp")
