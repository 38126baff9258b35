"""How the joint-limit penalty's weight changes learning when the limits bind.

    python benchmarks/probe_limit_weight.py --scale 0.7 --seeds 0 1 2 --weights 0 1 3 10 30 100 1000

The built-in assembly squeezed in time by ``--scale`` (every instant and hold
times the factor: at 0.7 the skill conditioned on the targets needs 129 % of
arm 1's joint-2 acceleration limit, so the search must bring it back within
the 90 % threshold), learned by the Gauss-Newton search (K = 100, at most
``--max-updates``) on the kinematic backend with ``[reward] limit_weight = w``.
``w = 0`` is the limit as a threshold only (no gradient toward it: what failing
such rollouts would give).  Prints one markdown row per (w, seed) and the median
rollouts to the thresholds per w (a miss counts what it spent).
"""

from __future__ import annotations

import argparse
import tempfile
import tomllib
import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from dereps.errors import DerepsWarning
from dereps.learn import config_for_method, learn


def _toml(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def squeezed_task(scale: float, weight: float, path: Path) -> Path:
    """The built-in assembly with every instant times ``scale`` and ``limit_weight = weight``."""
    data = tomllib.loads(resources.files("dereps.tasks").joinpath("assembly.toml").read_text())
    data["task"]["duration"] = round(data["task"]["duration"] * scale, 6)
    for g in data["grasps"]:
        g["time"] = round(g["time"] * scale, 6)
    for t in data["targets"]:
        t["time"] = round(t["time"] * scale, 6)
    for k in data["demonstrator"]["keys"]:
        k["time"] = round(k["time"] * scale, 6)
        if "hold" in k:
            k["hold"] = round(k["hold"] * scale, 6)
    data["reward"]["limit_weight"] = float(weight)
    path.write_text(_flat_toml(data))
    return path


def _flat_toml(doc: dict) -> str:
    """TOML of a task document: top-level tables, arrays of tables, nested tables one deep."""
    out = []
    for name, table in doc.items():
        if isinstance(table, list):
            for row in table:
                out.append(f"[[{name}]]")
                out += [f"{k} = {_toml(v)}" for k, v in row.items()]
                out.append("")
            continue
        out.append(f"[{name}]")
        nested = []
        for k, v in table.items():
            if isinstance(v, dict):
                nested.append((k, v))
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                nested += [(f"[{k}]", x) for x in v]
            else:
                out.append(f"{k} = {_toml(v)}")
        out.append("")
        for k, v in nested:
            if k.startswith("["):
                out.append(f"[[{name}.{k[1:-1]}]]")
            else:
                out.append(f'[{name}."{k}"]' if not k.replace("_", "").isalnum() else f"[{name}.{k}]")
            for kk, vv in v.items():
                if isinstance(vv, dict):
                    continue
                out.append(f"{kk} = {_toml(vv)}")
            out.append("")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=0.7)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--weights", type=float, nargs="+", default=[0, 1, 3, 10, 30, 100, 1000])
    ap.add_argument("--max-updates", type=int, default=40)
    args = ap.parse_args()
    print("| limit_weight | seed | success | rollouts | updates | speed / accel. usage |")
    print("|---|---|---|---|---|---|")
    med = {}
    with tempfile.TemporaryDirectory() as tmp:
        for w in args.weights:
            spent = []
            for seed in args.seeds:
                task = squeezed_task(args.scale, w, Path(tmp) / f"fast_{w:g}.toml")
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", DerepsWarning)
                    res = learn(config_for_method("gauss-newton", task=str(task), backend="kinematic",
                                                  seed=seed, max_updates=args.max_updates),
                                figures=False)
                spent.append(res.rollouts)
                m = res.metrics
                print(f"| {w:g} | {seed} | {'yes' if res.success else 'no'} | {res.rollouts} | "
                      f"{res.updates} | {m['joint_speed_usage']:.2f} / {m['joint_accel_usage']:.2f} |",
                      flush=True)
            med[w] = np.median(spent)
    print()
    print("median rollouts: " + ", ".join(f"w = {w:g}: {v:.0f}" for w, v in med.items()))


if __name__ == "__main__":
    main()
