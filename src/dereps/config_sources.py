"""Which option of a learning run came from where (``dereps config``).

:meth:`LearnConfig.for_task <dereps.learn.LearnConfig.for_task>` resolves a
run's options from layers, lowest first: the library's field defaults, the
method's switches and :data:`~dereps.learn.config.METHOD_DEFAULTS`, the task
file's ``[learn]``, ``[learn.METHOD]`` and ``[learn.METHOD.BACKEND]`` tables,
an explicit method's switches, and the command line.  :func:`explain_config`
returns the config :meth:`~dereps.learn.LearnConfig.for_task` makes (the
library's resolution and checks, not a copy of them) together with, for
every option, the highest layer that set it.  The layers are read here in
:meth:`~dereps.learn.LearnConfig.for_task`'s order and folded again; the fold
is checked to give the same config, so an attribution can never describe
another run than the one that runs.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from dereps.errors import DerepsError
from dereps.learn.config import (
    DEFAULT_METHODS,
    METHOD_DEFAULTS,
    METHODS,
    OPTIONS,
    SWITCHES,
    LearnConfig,
)
from dereps.tasks.spec import load_task

__all__ = ["ConfigSources", "explain_config", "LIBRARY", "COMMAND_LINE"]

#: The source of an option no layer sets: :class:`~dereps.learn.LearnConfig`'s field default.
LIBRARY = "library default"
#: The source of an option given by the caller (``dereps config/learn`` flags, ``--set``).
COMMAND_LINE = "command line"


class ConfigSourcesError(DerepsError):
    """The layers read here do not fold to the config the library makes (a bug to report)."""


@dataclass(frozen=True)
class ConfigSources:
    """A run's config and where each of its options came from.

    Attributes
    ----------
    config : LearnConfig
        What :meth:`LearnConfig.for_task` makes of the same arguments.
    method : str
        The method that runs (a name of :data:`~dereps.learn.METHODS`).
    method_source : str
        Where the method came from: ``"command line"``, ``"task [learn] method"``
        or ``"DEFAULT_METHODS[KIND]"`` (the task kind's default).
    sources : Mapping[str, str]
        For every name of :data:`~dereps.learn.config.OPTIONS`, its source:
        :data:`LIBRARY`, ``"method M (METHODS)"``, ``"method M (METHOD_DEFAULTS)"``,
        ``"task [learn]"``, ``"task [learn.M]"``, ``"task [learn.M.BACKEND]"``,
        ``"--method M"`` (an explicit method's switches) or :data:`COMMAND_LINE`.
    """

    config: LearnConfig
    method: str
    method_source: str
    sources: Mapping[str, str]

    def rows(self) -> list[tuple[str, Any, str]]:
        """``(option, value, source)`` for every option, in :data:`~dereps.learn.config.OPTIONS` order."""
        return [(name, getattr(self.config, name), self.sources[name]) for name in OPTIONS]


def explain_config(task: str, method: str | None = None, **overrides: Any) -> ConfigSources:
    """The config of a run and the source of each option (arguments as :meth:`LearnConfig.for_task`).

    Parameters
    ----------
    task : str
        Built-in task name or path of a TOML task file.
    method : str or None
        A name of :data:`~dereps.learn.METHODS` (None: the task's, else its kind's).
    **overrides
        Options of the command line; None values are not given.

    Raises
    ------
    DerepsError
        Whatever :meth:`LearnConfig.for_task` raises for these arguments
        (an unknown method or option, a value out of range: one line naming it).
    """
    config = LearnConfig.for_task(task, method=method, **overrides)
    spec = load_task(task)
    table = dict(spec.learn)
    task_method = table.pop("method", None)
    per_method = {k: dict(v) for k, v in dict(table.pop("methods", {})).items()}
    per_backend = {k: dict(v.pop("backends", {})) for k, v in per_method.items()}
    chosen = method or task_method or DEFAULT_METHODS[spec.kind]
    method_source = (COMMAND_LINE if method else "task [learn] method" if task_method
                     else f"DEFAULT_METHODS[{spec.kind}]")
    backend = str(overrides.get("backend") or LearnConfig.__dataclass_fields__["backend"].default)
    optimizer, *switches = METHODS[chosen]
    given = {k: v for k, v in overrides.items() if v is not None}
    layers: list[tuple[str, Mapping[str, Any]]] = [
        (f"method {chosen} (METHODS)", {"optimizer": optimizer, **dict(zip(SWITCHES, switches, strict=True))}),
        (f"method {chosen} (METHOD_DEFAULTS)", METHOD_DEFAULTS.get(chosen, {})),
        ("task [learn]", table if method is None else {k: v for k, v in table.items() if k not in SWITCHES}),
        (f"task [learn.{chosen}]", per_method.get(chosen, {})),
        (f"task [learn.{chosen}.{backend}]", per_backend.get(chosen, {}).get(backend, {})),
    ]
    if method is not None:
        layers.append((f"--method {method}", {"optimizer": optimizer,
                                              **dict(zip(SWITCHES, switches, strict=True))}))
    layers.append((COMMAND_LINE, given))
    values: dict[str, Any] = {}
    sources = {name: LIBRARY for name in OPTIONS}
    sources["task"] = COMMAND_LINE
    for label, layer in layers:
        values.update(layer)
        sources.update({k: label for k in layer if k in sources})
    folded = LearnConfig(**{"task": task, **values})
    if any(getattr(folded, f.name) != getattr(config, f.name) for f in fields(LearnConfig) if f.init):
        raise ConfigSourcesError(
            "dereps.config_sources: the layers read here do not give LearnConfig.for_task's config; "
            "the sources shown would be wrong (please report this)")
    return ConfigSources(config=config, method=chosen, method_source=method_source, sources=sources)
