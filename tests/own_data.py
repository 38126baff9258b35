"""A new user's own assembly task and recorded demonstrations (all seeded).

The task moves the parts elsewhere, puts t1 and t2 at other instants and
lasts longer than the built-in assembly; its file has no ``[demonstrator]``
table.  The recordings are made by the synthetic demonstrator on the same
key poses (a task file *with* the table), then degraded as real ones are:
100 Hz with jittered time stamps, an arbitrary wall-clock start, and
quaternions with ``w >= 0`` (so their sign flips wherever ``w`` crosses 0,
which it does all the time for a gripper pointing down).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dereps.demos import Demonstration
from dereps.skill import synthesize_demos
from dereps.tasks.spec import load_task

DURATION = 8.0
T1 = 3.0
T2 = 7.0
DOWN = "[0.0, 0.70710678, 0.70710678, 0.0]"  # fingers across x, pointing down

#: The task file of examples/my_task.toml (t1, t2 and the duration above are its values).
TASK = (Path(__file__).resolve().parents[1] / "examples" / "my_task.toml").read_text(encoding="utf-8")

DEMONSTRATOR = f"""
[demonstrator]
n_demos = 30
dt = 0.01

[[demonstrator.keys]]
time = 0.0
pos = [[0.30689, 0.35, 0.48688], [0.30689, -0.35, 0.48688]]
quat = [[0.0, 1.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]

[[demonstrator.keys]]
time = 1.8
pos = [[0.50, 0.23, 0.18], [0.50, -0.22, 0.18]]
quat = [{DOWN}, {DOWN}]

[[demonstrator.keys]]
time = {T1}
hold = 0.5
pos = [[0.50, 0.23, 0.10], [0.50, -0.22, 0.10]]
quat = [{DOWN}, {DOWN}]

[[demonstrator.keys]]
time = 4.6
pos = [[0.52, 0.18, 0.28], [0.52, -0.13, 0.28]]
quat = [{DOWN}, {DOWN}]

[[demonstrator.keys]]
time = 6.0
pos = [[0.55, 0.10, 0.35], [0.55, -0.07, 0.35]]
quat = [{DOWN}, {DOWN}]

[[demonstrator.keys]]
time = {T2}
hold = 0.8
pos = [[0.55, 0.08, 0.35], [0.55, -0.021, 0.35]]
quat = [{DOWN}, {DOWN}]
"""


def write_task(path: Path, *, demonstrator: bool = False, extra: str = "") -> Path:
    """The user's task file (without ``[demonstrator]`` unless asked), plus ``extra`` TOML."""
    path.write_text(TASK + (DEMONSTRATOR if demonstrator else "") + extra, encoding="utf-8")
    return path


def recordings(tmp: Path, seed: int = 0, n: int = 30) -> tuple[Demonstration, ...]:
    """``n`` recordings of the user's task as a lab records them (see the module docstring)."""
    spec = load_task(write_task(tmp / "with_demonstrator.toml", demonstrator=True))
    rng = np.random.default_rng(seed)
    clean = synthesize_demos(spec, rng, n)
    out = []
    for d in clean:
        t = d.time - d.time[0] + rng.uniform(1.6e9, 1.8e9)  # wall clock, s
        t = t + rng.uniform(-0.002, 0.002, t.shape)  # 100 Hz, jittered stamps
        poses = np.array(d.poses)
        q = poses[..., 3:]
        poses[..., 3:] = np.where(q[..., :1] < 0, -q, q)  # w >= 0
        out.append(Demonstration.from_arrays(t, poses))
    return tuple(out)
