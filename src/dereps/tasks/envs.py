"""Deprecated: the Gymnasium environments moved to :mod:`dereps.envs`.

Importing this module still registers the environment ids (so
``gym.make("dereps.tasks.envs:dereps/DualArmAssembly-v0")`` keeps working)
and issues a DeprecationWarning.
"""

from dereps.deprecation import warn_moved

warn_moved("dereps.tasks.envs", "dereps.envs", stacklevel=2)

from dereps.envs import *  # noqa: E402,F403
from dereps.envs import __all__  # noqa: E402,F401
