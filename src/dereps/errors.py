"""Exceptions raised by dereps.

Every error that a user can cause derives from :class:`DerepsError`, so that a
caller (and the CLI, which maps it to exit code 2) can catch one type.  The
subclasses say *what* was wrong; their messages name the offending key, shape
or value and, where there is a finite set of valid choices, list them.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "DerepsError",
    "InvalidInputError",
    "ConfigError",
    "UnknownNameError",
    "DemonstrationError",
    "TaskFileError",
    "NonFiniteRewardError",
    "CheckpointError",
    "OutputDirError",
    "BackendError",
    "JointLimitError",
    "ExportFileError",
    "DerepsWarning",
]


class DerepsError(Exception):
    """Base class of every error dereps raises on purpose."""


class InvalidInputError(DerepsError, ValueError):
    """An array argument has the wrong shape, dtype or non-finite entries."""


class ConfigError(DerepsError, ValueError):
    """A configuration value is out of its valid range."""


class UnknownNameError(ConfigError):
    """A name (method, backend, task, DoF group, ...) is not one of the valid ones.

    Parameters
    ----------
    kind : str
        What was named, e.g. ``"backend"``.
    name : str
        The name given.
    valid : iterable of str
        The valid names; listed in the message.
    """

    def __init__(self, kind: str, name: str, valid: Iterable[str]) -> None:
        self.kind = kind
        self.name = name
        self.valid = tuple(sorted(valid))
        super().__init__(
            f"unknown {kind} {name!r}; valid {kind}s are: {', '.join(self.valid)}"
        )


class DemonstrationError(DerepsError, ValueError):
    """Demonstrations cannot be used: bad file, bad columns, NaN, too few, ..."""


class TaskFileError(DerepsError, ValueError):
    """A task TOML file has an unknown, missing, mistyped or out-of-range key.

    The message is kept on one line: a key or value quoted from the file that
    holds a newline or another control character is shown escaped (``\\n``), so
    that the message names the offending key instead of breaking in two.
    """

    def __init__(self, message: str) -> None:
        super().__init__("".join(c if c.isprintable() else repr(c)[1:-1] for c in str(message)))


class NonFiniteRewardError(DerepsError, ValueError):
    """A reward is NaN or infinite; the update was not applied.

    Parameters
    ----------
    indices : iterable of int
        Indices of the samples whose reward is not finite.
    """

    def __init__(self, indices: Iterable[int], message: str | None = None) -> None:
        self.indices = tuple(int(i) for i in indices)
        shown = ", ".join(str(i) for i in self.indices[:10])
        more = "" if len(self.indices) <= 10 else f" (+{len(self.indices) - 10} more)"
        super().__init__(
            message
            or f"non-finite reward for sample(s) {shown}{more}; the update was not applied"
        )


class CheckpointError(DerepsError):
    """A checkpoint is missing, corrupted (checksum mismatch) or incompatible."""


class OutputDirError(DerepsError):
    """The output directory holds another run (use ``--resume`` or ``--force``)."""


class BackendError(DerepsError):
    """A simulation backend cannot be started or cannot execute the request."""


class JointLimitError(DerepsError, ValueError):
    """A joint trajectory leaves the robot's position, velocity, acceleration or jerk limits."""


class ExportFileError(DerepsError):
    """An export directory (``dereps export``) lacks a file, or holds one that does not fit it."""


class DerepsWarning(UserWarning):
    """Something a user should know that does not stop the run (e.g. a skill too fast for the robot)."""
