"""Fuzzing the task-file parser: every input either loads or raises a DerepsError
(a one-line message); no other exception escapes.

Two generators: structural mutations of the built-in tasks' TOML tables (a key
deleted, added or replaced by a value of any type and size, NaN/inf included)
and byte-level mutations of the TOML text read through :func:`load_task`.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections import Counter
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dereps.errors import DerepsError
from dereps.tasks.reward import check_thresholds
from dereps.tasks.spec import TaskSpec, load_task, parse_task

FUZZ = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])
NAMES = ("assembly", "grasp")


def _text(name: str) -> str:
    return resources.files("dereps.tasks").joinpath(f"{name}.toml").read_text()


BUILTIN = {n: tomllib.loads(_text(n)) for n in NAMES}

scalars = st.one_of(
    st.integers(-10**30, 10**30), st.integers(-3, 3),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e-300, 1e300]),
    st.text(max_size=8), st.booleans(),
)
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=12)


#: Both outcomes must be reached this often, or the fuzzer tests only one path.
MIN_EACH = 20


def accepts_or_rejects(thunk) -> str:
    """What ``dereps learn`` does with a task file before it runs: parse, check the
    thresholds against the metrics, build the rig.  Returns "loaded" or "rejected"."""
    try:
        spec = thunk()
        check_thresholds(spec)
        spec.rig.build()
    except DerepsError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, repr(msg)
        return "rejected"
    assert isinstance(spec, TaskSpec)
    assert math.isfinite(spec.duration) and spec.duration > 0
    assert spec.n_arms >= 1 and spec.thresholds
    return "loaded"


def _nodes(data: Any, path: tuple = ()) -> list[tuple]:
    out = [path]
    if isinstance(data, dict):
        for k, v in data.items():
            out += _nodes(v, (*path, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out += _nodes(v, (*path, i))
    return out


def test_structural_mutations_load_or_raise_a_dereps_error() -> None:
    outcomes = Counter(fuzz_structure())
    assert min(outcomes["loaded"], outcomes["rejected"]) >= MIN_EACH, outcomes


def fuzz_structure() -> list[str]:
    seen: list[str] = []

    @FUZZ
    @given(data=st.data())
    def run(data) -> None:
        seen.append(mutate_structure(data))

    run()
    return seen


def mutate_structure(data) -> str:
    name = data.draw(st.sampled_from(NAMES))
    doc = copy.deepcopy(BUILTIN[name])
    for _ in range(data.draw(st.integers(1, 3))):
        nodes = [p for p in _nodes(doc) if p]
        if not nodes:
            break
        path = data.draw(st.sampled_from(nodes))
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        last = path[-1]
        op = data.draw(st.sampled_from(["replace", "delete", "add", "scale"]))
        if op == "replace":
            parent[last] = data.draw(values)
        elif op == "delete":
            del parent[last]
        elif op == "add" and isinstance(parent, dict):
            parent[data.draw(st.text(min_size=1, max_size=8))] = data.draw(values)
        elif op == "scale" and isinstance(parent[last], (int, float)) and not isinstance(parent[last], bool):
            parent[last] = parent[last] * data.draw(st.sampled_from([-1, 0, 1e-9, 1e9, 2]))
    return accepts_or_rejects(lambda: parse_task(doc, f"{name}.toml"))


def test_byte_mutations_of_task_files_load_or_raise_a_dereps_error(tmp_path: Path) -> None:
    seen: list[str] = []

    @FUZZ
    @given(data=st.data())
    def run(data) -> None:
        seen.append(mutate_bytes(tmp_path, data))

    run()
    outcomes = Counter(seen)
    assert min(outcomes["loaded"], outcomes["rejected"]) >= MIN_EACH, outcomes


def mutate_bytes(tmp_path: Path, data) -> str:
    name = data.draw(st.sampled_from(NAMES))
    blob = bytearray(_text(name).encode())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(blob) - 1))
        op = data.draw(st.sampled_from(["flip", "delete", "insert", "truncate"]))
        if op == "flip":
            blob[i] = data.draw(st.integers(0, 255))
        elif op == "delete":
            del blob[i:i + data.draw(st.integers(1, 40))]
        elif op == "insert":
            blob[i:i] = data.draw(st.sampled_from(
                [b"=", b"[", b"]", b"\n", b'"', b"nan", b"-inf", b"1e400", b"[x]\n", b"\xff", b"0"]))
        else:
            del blob[i:]
        if not blob:
            break
    p = tmp_path / "fuzz.toml"
    p.write_bytes(bytes(blob))
    return accepts_or_rejects(lambda: load_task(p))


@pytest.mark.parametrize("name", NAMES)
def test_unmutated_builtins_load(name: str) -> None:
    assert parse_task(copy.deepcopy(BUILTIN[name]), f"{name}.toml").name == name

