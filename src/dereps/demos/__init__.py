"""Demonstrations: the record, file formats (npz, CSV, HDF5) and a synthetic demonstrator.

Poses are ``(x, y, z, qw, qx, qy, qz)`` per arm: metres and unit quaternions in
(w, x, y, z) order, world frame; times in seconds.  See ``docs/demonstrations.md``.
"""

from dereps.demos.demonstration import Demonstration, validate_demonstrations
from dereps.demos.demonstrator import DemonstratorConfig, DemonstratorSpec, KeyPose, demonstrate
from dereps.demos.io import FORMATS, load_demonstrations, save_demonstrations

__all__ = [
    "Demonstration",
    "validate_demonstrations",
    "load_demonstrations",
    "save_demonstrations",
    "FORMATS",
    "KeyPose",
    "DemonstratorConfig",
    "DemonstratorSpec",
    "demonstrate",
]
