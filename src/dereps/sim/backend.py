"""The simulation backend protocol and the backend registry.

A backend turns a batch of commanded TCP pose trajectories
(:class:`~dereps.sim.rollout.PoseCommand`) into what the rig and the task
objects actually did (:class:`~dereps.sim.rollout.Rollout`).  Two exist:

``"kinematic"``
    :class:`dereps.sim.kinematic.KinematicBackend` -- IK, a first-order
    joint tracking model with velocity/acceleration limits, rigid grasp
    attachments; no contact physics; milliseconds per batch.
``"mujoco"``
    :class:`dereps.sim.mujoco.backend.MujocoBackend` -- contact physics
    (imported lazily: MuJoCo is an optional dependency).

Every backend checks its command with
:func:`dereps.sim.command.validate_command` (re-exported here); the
backends do not import this module, so the registry can import them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from dereps.errors import UnknownNameError
from dereps.sim.command import validate_command
from dereps.sim.rollout import PoseCommand, Rollout

if TYPE_CHECKING:
    from dereps.robots.rig import Rig
    from dereps.sim.scene import Scene

__all__ = ["Backend", "BACKENDS", "make_backend", "validate_command"]

BACKENDS = ("kinematic", "mujoco")


@runtime_checkable
class Backend(Protocol):
    """What the learn loop needs from a simulation backend.

    Attributes
    ----------
    name : str
        Registry name (``"kinematic"``, ``"mujoco"``); also ``Rollout.backend``.
    rig : dereps.robots.Rig
        The arms and their base.
    scene : dereps.sim.scene.Scene
        Task objects and grasp events.
    """

    name: str
    rig: Rig
    scene: Scene

    def execute(self, command: PoseCommand) -> Rollout:
        """Execute a batch of commanded pose trajectories; see :mod:`dereps.sim.rollout`."""
        ...


def make_backend(name: str, rig: Rig, scene: Scene, **options: Any) -> Backend:
    """Construct the backend called ``name``.

    Parameters
    ----------
    name : str
        One of :data:`BACKENDS`.
    rig : dereps.robots.Rig
    scene : dereps.sim.scene.Scene
    **options
        Backend-specific keyword options (e.g. ``tau`` for the kinematic one).

    Raises
    ------
    UnknownNameError
        ``name`` is not in :data:`BACKENDS`.
    """
    if name == "kinematic":
        from dereps.sim.kinematic import KinematicBackend

        return KinematicBackend(rig, scene, **options)
    if name == "mujoco":
        from dereps.sim.mujoco.backend import MujocoBackend  # lazy: optional dependency

        return MujocoBackend(rig, scene, **options)
    raise UnknownNameError("backend", name, BACKENDS)
