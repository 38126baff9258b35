"""A benchmark protocol: tune each method on its own seeds, then evaluate on others, on equal footing.

A comparison of methods means something only if (1) the seeds a table reports
were not used for any choice, (2) everything that is not the method itself is
the same for every method, and (3) every method was tuned the same way.  A
protocol file says all three, and :func:`run_protocol` runs it::

    [protocol]
    task = "assembly"
    backend = "kinematic"
    tune_seeds = [0, 10]        # first seed, count: every choice is made on these
    eval_seeds = [100, 50]      # reported, never used for a choice
    max_updates = 300
    max_rollouts = 6000         # one budget of rollouts for every method (optional)

    [footing]                   # the same for every method (FOOTING; unset keys: the library's)
    start = "conditioned"

    [methods.gauss-newton]      # a grid, swept on the tuning seeds
    kl_bound = [1.0, 2.0, 4.0]
    [methods.reps]
    kl_bound = [0.5, 1.0, 2.0]
    [methods.promp-condition]   # no grid: one setting

Every :data:`FOOTING` option is passed to every method, with the value of
``[footing]`` or the library's default, so a task file's ``[learn.METHOD]``
table (which can give one method a conditioned start or a task-shaped search
space) cannot put one method on other footing.  For each method, every
setting of its grid (the product of its lists) runs on the tuning seeds; the
setting kept is the one with the highest success rate, then the lowest median
of rollouts to threshold (a run that misses counts with every rollout it
spent), then the first in the grid.  The kept settings then run on the
evaluation seeds.  Each run is a ``dereps bench`` of one method and one
setting in its own directory, so a protocol resumes as a benchmark does.

Outputs, in the protocol directory: ``tune/METHOD/NNN/`` and
``eval/METHOD/`` (benchmark directories), ``tuning.json`` (every setting
tried, its statistics, the one kept), ``protocol.json`` (the protocol, the
kept settings, the evaluation statistics) and ``protocol.md`` (the
evaluation table, every setting tried, and the command).
"""

from __future__ import annotations

import itertools
import json
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dereps.atomic import atomic_write_text
from dereps.bench.config import BENCH_METHODS, BenchConfig
from dereps.bench.runner import run_bench
from dereps.errors import ConfigError, UnknownNameError

__all__ = ["FOOTING", "Protocol", "load_protocol", "run_protocol", "rank_key"]

#: The options that are not the method itself: every method of a protocol gets the same
#: value (``[footing]``, else the library's default).
FOOTING = ("start", "search_pos_std", "search_rot_std", "search_spacing", "prior_scale",
           "repeat_rollouts", "repeat_pos_std", "repeat_rot_std")

#: Keys of a protocol file's ``[protocol]`` table.
PROTOCOL_KEYS = ("task", "backend", "tune_seeds", "eval_seeds", "max_updates", "max_rollouts",
                 "workers", "ray")

#: Largest protocol file read (a protocol is a few tables).
MAX_PROTOCOL_BYTES = 1 << 20

#: The most settings one method's grid may have (a grid is run on every tuning seed).
MAX_GRID = 64


def _seed_pair(name: str, v: Any) -> tuple[int, int]:
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or not all(isinstance(x, int) and not isinstance(x, bool) for x in v)):
        raise ConfigError(f"{name} must be [first seed, count] (two integers), got {v!r}")
    if v[0] < 0 or v[1] < 1:
        raise ConfigError(f"{name}: the first seed must be >= 0 and the count >= 1, got {list(v)}")
    return int(v[0]), int(v[1])


@dataclass(frozen=True)
class Protocol:
    """A protocol (module docstring): task, seeds, footing, each method's grid.

    Attributes
    ----------
    task, backend : str
    tune_seeds, eval_seeds : tuple of (int, int)
        First seed and count; the two ranges must not overlap.
    max_updates : int
    max_rollouts : int or None
        The rollout budget of every run (``LearnConfig.max_rollouts``).
    footing : dict
        The :data:`FOOTING` options given (the rest take the library's defaults).
    grids : dict of str to dict of str to list
        Each method's options and the values to try.
    workers : int or None
    ray : str or None
    """

    task: str
    backend: str
    tune_seeds: tuple[int, int]
    eval_seeds: tuple[int, int]
    grids: dict[str, dict[str, list[Any]]]
    footing: dict[str, Any] = field(default_factory=dict)
    max_updates: int = 300
    max_rollouts: int | None = None
    workers: int | None = None
    ray: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "tune_seeds", _seed_pair("tune_seeds", self.tune_seeds))
        object.__setattr__(self, "eval_seeds", _seed_pair("eval_seeds", self.eval_seeds))
        (t0, tn), (e0, en) = self.tune_seeds, self.eval_seeds
        if t0 < e0 + en and e0 < t0 + tn:
            raise ConfigError(f"tune_seeds {t0}..{t0 + tn - 1} and eval_seeds {e0}..{e0 + en - 1} "
                              "overlap: a reported seed must not have been used for a choice")
        if not isinstance(self.grids, Mapping) or not self.grids:
            raise ConfigError("a protocol needs at least one method ([methods.NAME] tables)")
        for m, grid in self.grids.items():
            if m not in BENCH_METHODS:
                raise UnknownNameError("method", m, BENCH_METHODS)
            if m == "dapg" and grid:
                raise ConfigError("dapg runs with its released code's settings; give it no grid")
            for k, values in grid.items():
                if k in FOOTING:
                    raise ConfigError(f"[methods.{m}] sets {k!r}, an option of the footing: set it "
                                      "in [footing], for every method")
                if not isinstance(values, list) or not values:
                    raise ConfigError(f"[methods.{m}] {k} must be a non-empty list of values to try, "
                                      f"got {values!r}")
            if len(self.settings(m)) > MAX_GRID:
                raise ConfigError(f"[methods.{m}]: {len(self.settings(m))} settings, at most {MAX_GRID}")
        unknown = set(self.footing) - set(FOOTING)
        if unknown:
            raise ConfigError(f"[footing] {sorted(unknown)[0]!r} is not a footing option; "
                              f"valid options are: {', '.join(FOOTING)}")
        for m in self.grids:  # every setting builds: an error now, not after hours of tuning
            for s in self.settings(m):
                self.bench_config(m, s, self.tune_seeds)

    def settings(self, method: str) -> list[dict[str, Any]]:
        """The settings of ``method``'s grid, in grid order (one empty setting without a grid)."""
        grid = self.grids[method]
        keys = list(grid)
        return [dict(zip(keys, values, strict=True)) for values in itertools.product(*grid.values())]

    def footing_options(self) -> dict[str, Any]:
        """Every :data:`FOOTING` option with its value: ``[footing]``'s, else the library's."""
        from dereps.learn.config import LearnConfig

        defaults = LearnConfig()
        return {k: self.footing.get(k, getattr(defaults, k)) for k in FOOTING}

    def bench_config(self, method: str, setting: Mapping[str, Any], seeds: tuple[int, int]) -> BenchConfig:
        """The one-method benchmark of ``method`` with ``setting`` on ``seeds``."""
        opts = dict(setting)
        budget = {k: opts.pop(k) for k in ("rollouts", "kl_bound") if k in opts}
        if method != "dapg":
            opts.update(self.footing_options())
            if self.max_rollouts is not None:
                opts["max_rollouts"] = self.max_rollouts
        return BenchConfig(task=self.task, methods=(method,), seeds=seeds[1], seed_start=seeds[0],
                           backend=self.backend, max_updates=self.max_updates,
                           workers=self.workers, ray=self.ray, options=opts, **budget)


def load_protocol(path: str | Path) -> Protocol:
    """Read and check a protocol file (module docstring).

    Raises
    ------
    ConfigError
        A missing or unknown key, overlapping seeds, a grid that is not a
        list of values, an option of the footing in a method's grid.
    """
    from dereps.readers import read_bytes

    raw = read_bytes(path, max_bytes=MAX_PROTOCOL_BYTES, error=ConfigError, what="protocol file")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: not a TOML protocol file ({exc})") from None
    head = data.get("protocol")
    if not isinstance(head, dict):
        raise ConfigError(f"{path}: a protocol file needs a [protocol] table")
    unknown = (set(data) - {"protocol", "footing", "methods"}) | (set(head) - set(PROTOCOL_KEYS))
    if unknown:
        raise ConfigError(f"{path}: unknown key {sorted(unknown)[0]!r}; the tables are [protocol] "
                          f"({', '.join(PROTOCOL_KEYS)}), [footing] and [methods.NAME]")
    for k in ("task", "backend", "tune_seeds", "eval_seeds"):
        if k not in head:
            raise ConfigError(f"{path}: [protocol] needs {k!r}")
    task = head["task"]
    if isinstance(task, str) and task.endswith(".toml") and not Path(task).is_absolute():
        # relative to the protocol file; written relative to the working directory where it
        # lies below it, so that records carry no machine path
        full = (Path(path).parent / task).resolve()
        try:
            task = str(full.relative_to(Path.cwd().resolve()))
        except ValueError:
            task = str(full)
    return Protocol(task=task, backend=head["backend"], tune_seeds=head["tune_seeds"],
                    eval_seeds=head["eval_seeds"], grids=dict(data.get("methods", {})),
                    footing=dict(data.get("footing", {})), max_updates=head.get("max_updates", 300),
                    max_rollouts=head.get("max_rollouts"), workers=head.get("workers"),
                    ray=head.get("ray"))


def rank_key(stats: Mapping[str, Any], index: int) -> tuple[float, float, int]:
    """Sort key of a tuned setting: success rate (higher first), median rollouts, grid order."""
    med = stats.get("rollouts_to_threshold", {}).get("median")
    return (-float(stats["success_rate"]), float(med) if med is not None else np.inf, index)


def _row(method: str, stats: Mapping[str, Any], setting: Mapping[str, Any], label: str | None = None) -> str:
    r = stats["rollouts_to_threshold"]
    u = stats["updates_to_threshold"]
    n = len(r["values"])
    shape = stats.get("shape_distance_median")

    def fmt(d: Mapping[str, Any]) -> str:
        return "-" if d.get("median") is None else f"{d['median']:.0f} ({d['q25']:.0f}-{d['q75']:.0f})"

    kept = ", ".join(f"{k} = {v}" for k, v in setting.items()) or "(the method's own)"
    return (f"| {label or method} | {kept} | {round(stats['success_rate'] * n)}/{n} | {fmt(r)} | {fmt(u)} | "
            f"{'-' if shape is None else f'{1e3 * shape:.1f}'} |")


def run_protocol(protocol: Protocol, out: str | Path, *, progress: bool | str = False,
                 command: str | None = None, force: bool = False) -> dict[str, Any]:
    """Tune every method on the tuning seeds, evaluate the kept settings; write the outputs.

    Returns
    -------
    dict
        The content of ``protocol.json``.
    """
    out = Path(out)
    tried: dict[str, list[dict[str, Any]]] = {}
    kept: dict[str, dict[str, Any]] = {}
    for m in protocol.grids:
        tried[m] = []
        for i, setting in enumerate(protocol.settings(m)):
            res = run_bench(protocol.bench_config(m, setting, protocol.tune_seeds),
                            out / "tune" / m / f"{i:03d}", progress=progress, figures=False,
                            force=force, command=command)
            stats = res["methods"][m]
            tried[m].append({"setting": setting, "success_rate": stats["success_rate"],
                             "rollouts_to_threshold": stats["rollouts_to_threshold"],
                             "updates_to_threshold": stats["updates_to_threshold"],
                             "shape_distance_median": stats["shape_distance_median"]})
        best = min(range(len(tried[m])), key=lambda i: rank_key(tried[m][i], i))
        kept[m] = tried[m][best]["setting"]
    atomic_write_text(out / "tuning.json", json.dumps({"tried": tried, "kept": kept}, indent=1) + "\n")
    evaluated: dict[str, Any] = {}
    for m, setting in kept.items():
        res = run_bench(protocol.bench_config(m, setting, protocol.eval_seeds), out / "eval" / m,
                        progress=progress, figures=False, force=force, command=command)
        evaluated[m] = res["methods"][m]
    record = {"protocol": asdict(protocol), "footing": protocol.footing_options(), "kept": kept,
              "eval": evaluated, "command": command or ""}
    atomic_write_text(out / "protocol.json", json.dumps(record, indent=1, default=str) + "\n")
    atomic_write_text(out / "protocol.md", protocol_markdown(protocol, tried, kept, evaluated, command))
    return record


def protocol_markdown(protocol: Protocol, tried: Mapping[str, list[dict[str, Any]]],
                      kept: Mapping[str, Mapping[str, Any]], evaluated: Mapping[str, Any],
                      command: str | None) -> str:
    """The evaluation table, the footing, and every setting tried (``protocol.md``)."""
    (t0, tn), (e0, en) = protocol.tune_seeds, protocol.eval_seeds
    footing = ", ".join(f"{k} = {v}" for k, v in protocol.footing_options().items())
    budget = f"{protocol.max_updates} updates" + (
        f", {protocol.max_rollouts} rollouts" if protocol.max_rollouts is not None else "")
    lines = [f"### {protocol.task} on {protocol.backend}: evaluation seeds {e0}-{e0 + en - 1} "
             f"(settings chosen on seeds {t0}-{t0 + tn - 1})", "",
             f"Every method: {footing}; at most {budget}.", "",
             "| method | setting (chosen on the tuning seeds) | success | rollouts to threshold, "
             "median (IQR) | updates to threshold, median (IQR) | shape distance mm, median |",
             "|---|---|---|---|---|---|"]
    lines += [_row(m, evaluated[m], kept[m]) for m in kept]
    lines += ["", "Settings tried on the tuning seeds (kept: the highest success rate, then the "
              "lowest median of rollouts):", "",
              "| method | setting | success | rollouts to threshold, median (IQR) | updates to threshold, median (IQR) | shape distance mm, median |",
              "|---|---|---|---|---|---|"]
    for m, rows in tried.items():
        for t in rows:
            stats = {**t, "shape_distance_median": t.get("shape_distance_median")}
            lines.append(_row(m, stats, t["setting"], m + (" (kept)" if t["setting"] == kept[m] else "")))
    lines += ["", f"Produced by: `{command}`" if command else ""]
    return "\n".join(lines).rstrip() + "\n"
