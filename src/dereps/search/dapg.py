"""Deprecated: the DAPG baseline moved to :mod:`dereps.baselines.dapg`.

``from dereps.search.dapg import X`` still works and issues a DeprecationWarning.
"""

from dereps.deprecation import moved_to

__getattr__ = moved_to("dereps.search.dapg", "dereps.baselines.dapg")
