"""Resuming a run: its checkpoint, checked field by field against the run's configuration."""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dereps.checkpoint import load_checkpoint, previous_path
from dereps.errors import (
    CheckpointError,
)
from dereps.learn.config import OPTIONS, LearnConfig

__all__ = ["load_resume_state", "check_meta"]


def load_resume_state(ckpt_path: Path, config: LearnConfig) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    try:
        state, meta = load_checkpoint(ckpt_path)
    except CheckpointError as exc:
        prev = previous_path(ckpt_path)
        if not prev.is_file():
            raise
        try:
            state, meta = load_checkpoint(prev)
        except CheckpointError as exc2:
            raise CheckpointError(f"{exc}; the previous checkpoint is bad too: {exc2}") from None
        sys.stderr.write(
            f"warning: {exc}; resuming from the previous checkpoint {prev.name} "
            f"(update {int(state.get('search.updates', -1))})\n"
        )
    check_meta(meta, ckpt_path)
    # the budget may change: a run is a prefix of a longer one (nothing else depends on
    # it); the task and the demonstrations are compared by their content (SHA-256), so
    # the same files under another path (absolute or relative) are the same run
    free = {"threads", "max_updates"}
    free |= {"task"} if "task_sha256" in meta else set()
    free |= {"demos"} if "demos_sha256" in meta else set()
    # an option added since the checkpoint was written has its default there
    added = {f.name: f.default for f in dataclasses.fields(LearnConfig)
             if f.name in OPTIONS and f.name not in meta["config"]}
    saved = {k: v for k, v in {**added, **meta["config"]}.items() if k not in free}
    now = {k: v for k, v in config.to_json().items() if k not in free}
    if saved != now:
        diff = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
        raise CheckpointError(
            f"the checkpoint was written with a different configuration ({', '.join(diff)}); "
            "resume with the same options"
        )
    if "history" not in state:
        raise CheckpointError(f"checkpoint {ckpt_path} lacks the history; it was not written by learn()")
    done = meta["updates"]
    if config.max_updates < done:
        raise CheckpointError(
            f"the checkpoint is at update {done}; resume with max_updates >= {done} "
            f"(got {config.max_updates})"
        )
    return state, meta


#: Type and range of every checkpoint meta field learn() writes (None: may be null).
_META_INTS = {"updates": False, "n_rollouts": False, "first_success": True}
_META_FLOATS = ("max_kl", "wall_s")
_META_STRINGS = {"rng": True, "demos_sha256": False, "task_sha256": False}  # required?
_INT_MAX = 2**63 - 1


def check_meta(meta: Mapping[str, Any], path: Path) -> None:
    """Refuse checkpoint metadata with a missing field, a wrong type or an out-of-range value.

    The checksum proves only that the file is what some writer wrote; this
    makes sure it is what :func:`learn` writes, before any value is used.

    Raises
    ------
    CheckpointError
        Naming the field, its value and what it must be.
    """
    def bad(key: str, what: str) -> CheckpointError:
        shown = repr(meta.get(key))
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        return CheckpointError(f"checkpoint {path}: meta field {key!r} = {shown} must be {what}; "
                               "it was not written by learn()")

    for key in ("config", *_META_INTS, *_META_FLOATS, "rng"):
        if key not in meta:
            raise CheckpointError(f"checkpoint {path} lacks {key!r}; it was not written by learn()")
    if not isinstance(meta["config"], dict):
        raise bad("config", "a table of the run's options")
    for key, nullable in _META_INTS.items():
        v = meta[key]
        if v is None and nullable:
            continue
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= _INT_MAX:
            raise bad(key, f"an integer in [0, {_INT_MAX}]" + (" or null" if nullable else ""))
    if meta["first_success"] is not None and meta["first_success"] > meta["updates"]:
        raise bad("first_success", f"at most the update count ({meta['updates']}) or null")
    for key in _META_FLOATS:
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise bad(key, "a finite number >= 0")
    for key, required in _META_STRINGS.items():
        if (required or key in meta) and not isinstance(meta.get(key), str):
            raise bad(key, "a string")
