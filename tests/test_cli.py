"""The command line: help and version, and for bad input exit code 2 with one line on
stderr and no traceback (``--debug`` shows it), with nothing written."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dereps import __version__
from dereps.cli import app
from dereps.demos import save_demonstrations
from dereps.skill import synthesize_demos
from dereps.tasks.spec import builtin_tasks, load_task

COMMANDS = ("learn", "demos", "render", "export", "bench", "tasks")
runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def test_help_of_every_command() -> None:
    r = invoke("--help")
    assert r.exit_code == 0
    for c in COMMANDS:
        assert c in r.stdout
        h = invoke(c, "--help")
        assert h.exit_code == 0 and "Usage: " in h.stdout and "--help" in h.stdout, c
    for opt in ("--max-updates", "--rollouts", "--kl-bound", "--resume", "--force", "--backend"):
        assert opt in invoke("learn", "--help").stdout
    for opt in ("--seeds", "--ray", "--workers", "--method"):
        assert opt in invoke("bench", "--help").stdout


def test_learn_help_names_every_method() -> None:
    import typer.main

    from dereps.learn.config import METHODS

    cmd = typer.main.get_command(app).commands["learn"]  # type: ignore[attr-defined]
    text = next(p.help for p in cmd.params if p.name == "method")
    words = set(re.findall(r"[a-z][a-z+-]*", text))
    missing = [m for m in METHODS if m not in words]
    assert not missing, missing


def test_version() -> None:
    r = invoke("--version")
    assert r.exit_code == 0 and r.stdout.strip() == f"dereps {__version__}"


def test_tasks_lists_the_builtins() -> None:
    r = invoke("tasks")
    assert r.exit_code == 0
    assert [ln.split()[0] for ln in r.stdout.splitlines()] == list(builtin_tasks())
    assert {"assembly", "grasp"} <= set(builtin_tasks())


# ----------------------------------------------------------------- bad input
def to_toml(doc: dict, prefix: str = "") -> str:
    """A minimal TOML writer for task tables (numbers, strings, bools, arrays, tables)."""
    scalars = {k: v for k, v in doc.items() if not isinstance(v, dict)
               and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))}
    lines = [f"{k} = {json.dumps(v)}" for k, v in scalars.items()]
    for k, v in doc.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            lines += ["", f"[{name}]", to_toml(v, name + ".")]
        elif k not in scalars:
            for item in v:
                lines += ["", f"[[{name}]]", to_toml(item, name + ".")]
    return "\n".join(lines)


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """Malformed demonstration and task files (each made from a valid one)."""
    d = tmp_path_factory.mktemp("bad")
    demos = synthesize_demos(load_task("assembly"), np.random.default_rng(0), 3)
    good = save_demonstrations(demos, d / "good.npz")
    with np.load(good) as z:
        base = dict(z)

    def npz(name: str, **change) -> Path:
        arrays = {**base, **change}
        for k in [k for k, v in change.items() if v is None]:
            arrays.pop(k)
        p = d / f"{name}.npz"
        with open(p, "wb") as f:
            np.savez(f, **arrays)
        return p

    t0, p0 = base["time_0"], base["poses_0"]
    nan = p0.copy()
    nan[5, 0, 1] = np.nan
    zq = p0.copy()
    zq[3, 1, 3:] = 0.0
    back = t0.copy()
    back[4] = back[2]
    dup = t0.copy()
    dup[4] = dup[3]
    out = {
        "missing": d / "nope.npz",
        "truncated": d / "truncated.npz",
        "wrong_key": npz("wrong_key", poses_1=None, pose_1=base["poses_1"]),
        "wrong_dtype": npz("wrong_dtype", time_0=t0.astype("U20")),
        "nan": npz("nan", poses_0=nan),
        "non_monotonic": npz("non_monotonic", time_0=back),
        "duplicate_time": npz("duplicate_time", time_0=dup),
        "one_demo": npz("one_demo", n_demos=np.array(1), time_1=None, poses_1=None, time_2=None,
                        poses_2=None),
        "arm_counts": npz("arm_counts", poses_1=base["poses_1"][:, :1]),
        "zero_quat": npz("zero_quat", poses_0=zq),
        "pickle": npz("pickle", time_0=np.array([1.0, "a"], dtype=object)),
        "bad_toml": d / "bad.toml",
        "unknown_key": d / "unknown.toml",
    }
    out["truncated"].write_bytes(good.read_bytes()[:5000])
    out["bad_toml"].write_text("[task\nname = 1\n")
    src = (Path(load_task.__code__.co_filename).parent / "assembly.toml").read_text()
    out["unknown_key"].write_text(src.replace("[task]\n", "[task]\ncolour = 'red'\n", 1))
    doc = tomllib.loads(src)
    assert load_task(_write(d / "same.toml", to_toml(doc))).name == "assembly"  # the writer works
    doc["demonstrator"]["keys"][2]["pos"][1] = [1.6, -0.2, 0.3]
    out["unreachable"] = _write(d / "unreachable.toml", to_toml(doc))
    doc = tomllib.loads(src)
    doc["grasps"][0]["tolerance"] = -0.01
    out["negative_tolerance"] = _write(d / "negtol.toml", to_toml(doc))
    doc = tomllib.loads(src)
    doc["targets"][-1]["time"] = doc["targets"][0]["time"]  # t2 = t1
    out["t2_le_t1"] = _write(d / "t2.toml", to_toml(doc))
    # hostile inputs: what hangs, exhausts memory or escapes as a traceback
    os.mkfifo(d / "fifo.npz")
    os.mkfifo(d / "fifo.toml")
    out["fifo_demos"], out["fifo_task"] = d / "fifo.npz", d / "fifo.toml"
    zero = d / "zero_csv"
    save_demonstrations(demos, zero)
    (zero / "demo_001.csv").unlink()
    (zero / "demo_001.csv").symlink_to("/dev/zero")
    out["zero_csv"] = zero
    doc = tomllib.loads(src)
    doc["demonstrator"]["keys"][-1]["hold"] = 1e9
    out["hold_1e9"] = _write(d / "hold.toml", to_toml(doc))
    doc = tomllib.loads(src)
    doc["demonstrator"]["dt"] = 1e-9
    out["dt_1e-9"] = _write(d / "dt.toml", to_toml(doc))
    doc = tomllib.loads(src)
    doc["task"]["n_steps"] = 2**70
    out["int_beyond_int64"] = _write(d / "bigint.toml", to_toml(doc))
    doc = tomllib.loads(src)
    doc["targets"][0]["pos"] = [1e300, 0.0, 0.0]
    out["huge_pos"] = _write(d / "huge.toml", to_toml(doc))
    far = p0.copy()
    far[3, 0, 0] = 1e300
    out["huge_demo_pos"] = npz("huge_demo_pos", poses_0=far)
    out["two_steps"] = npz("two_steps", **{f"{k}_{i}": base[f"{k}_{i}"][:2]
                                           for k in ("time", "poses") for i in range(3)})
    out["deep"] = _write(d / "deep.toml", src.replace("n_steps = 125", "n_steps = " + "[" * 3000
                                                       + "]" * 3000, 1))
    return out


def _write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p


#: (arguments, what the message must contain); FILE:<name> is replaced by a file path.
BAD = [
    (["learn", "--rollouts", "1"], "rollouts (K) must be an integer >= 2, got 1"),
    (["learn", "--method", "dereps", "--kl-bound", "0"], "kl_bound (epsilon) must be in (0, log K) = (0, 4.605) for K = 100, got 0.0"),
    (["learn", "--method", "reps", "--kl-bound", "4.7"], "must be in (0, log K)"),
    (["learn", "--method", "dereps", "--rollouts", "10", "--kl-bound", "2.31"], "(0, 2.303) for K = 10"),
    (["learn", "--kl-bound", "-1"], "kl_bound must be > 0, got -1.0"),
    (["learn", "--n-basis", "1"], "n_basis (basis functions per DoF) must be an integer >= 2, got 1"),
    (["learn", "--max-updates", "0"], "max_updates must be an integer >= 1, got 0"),
    (["learn", "--seed", "-3"], "seed must be >= 0"),
    (["learn", "--n-demos", "1"], "n_demos must be >= 2"),
    (["learn", "--method", "dreps"], "unknown method 'dreps'; valid methods are: cmaes, dereps, dereps-nolfd, gauss-newton, promp-condition, prompt, reps, reps+buffer, reps+expand, reps+revisit, reps+revisit+buffer, reps-nolfd"),
    (["learn", "--method", "cmaes", "--revisit"], "the search mechanisms belong to REPS"),
    (["learn", "--revisit-mode", "both"], "unknown revisit_mode 'both'; valid revisit_modes are: mean, policy"),
    (["learn", "--buffer-decay", "0"], "buffer decay must be in (0, 1], got 0.0"),
    (["learn", "--threads", "0"], "threads must be >= 1, got 0"),
    (["learn", "--set", "foo=1"], "--set foo: not an option here; valid keys are: expansion_factor"),
    (["learn", "--set", "gn_reuse=x"], "--set gn_reuse=x: expected an integer"),
    (["learn", "--set", "gn_reuse"], "--set 'gn_reuse': expected KEY=VALUE"),
    (["learn", "--method", "gauss-newton", "--set", "gn_cov_rate=0"], r"cov_rate must be in (0, 1], got 0.0"),
    (["bench", "--set", "rollouts=3"], "--set rollouts: not an option here"),
    (["learn", "--backend", "bullet"], "unknown backend 'bullet'; valid backends are: kinematic, mujoco"),
    (["learn", "--task", "assmbly"], "unknown task 'assmbly'; valid tasks are: " + ", ".join(builtin_tasks())),
    (["learn", "--task-file", "FILE:missing.toml"], "does not exist"),
    (["learn", "--task-file", "FILE:bad_toml"], "not valid TOML"),
    (["learn", "--task-file", "FILE:unknown_key"], "task.colour"),
    (["learn", "--task-file", "FILE:negative_tolerance"], "tolerance"),
    (["learn", "--task-file", "FILE:t2_le_t1"], "(dock, arm 1) at t2 = 2 s must come after arm 1's grasp at t1 = 2 s"),
    (["learn", "--task-file", "FILE:unreachable"],
     "key pose(s) out of reach: arm 1 at demonstrator.keys[2] (t = 2 s, pos [1.6, -0.2, 0.3] m)"),
    (["learn", "--demos", "FILE:missing"], "nope.npz"),
    (["learn", "--demos", "FILE:truncated"], "truncated.npz"),
    (["learn", "--demos", "FILE:wrong_key"], "unexpected key(s) 'pose_1'"),
    (["learn", "--demos", "FILE:wrong_dtype"], "time_0"),
    (["learn", "--demos", "FILE:nan"], "NaN"),
    (["learn", "--demos", "FILE:non_monotonic"], "increas"),
    (["learn", "--demos", "FILE:duplicate_time"], "increas"),
    (["learn", "--demos", "FILE:one_demo"], "at least 2 demonstrations"),
    (["learn", "--demos", "FILE:arm_counts"], "arm"),
    (["learn", "--demos", "FILE:zero_quat"], "zero"),
    (["learn", "--demos", "FILE:pickle"], "pickle"),
    (["learn", "--resume", "--force"], "pass one of them"),
    (["learn", "--resume"], "holds no checkpoint"),
    (["demos", "--n", "1"], "--n must be >= 2, got 1"),
    (["demos", "--format", "xls"], "xls"),
    (["demos", "--task", "assmbly"], "valid tasks are: " + ", ".join(builtin_tasks())),
    (["bench", "--method", "dreps"], "unknown method 'dreps'; valid methods are: "),
    (["bench", "--seeds", "0"], "seeds must be an integer >= 1, got 0"),
    (["bench", "--task", "assmbly"], "unknown task 'assmbly'"),
    (["bench", "--workers", "0"], "workers must be >= 1"),
    (["render", "FILE:missing_dir"], "missing_dir"),
    # hostile inputs (each used to hang, run out of memory or print a traceback)
    (["learn", "--rollouts", "1000000000"], "rollouts (K) must be an integer in [2, 100000], got 1000000000"),
    (["learn", "--rollouts", "90000"], "rollouts K = 90000 (125 steps, 2 arms, 420 weights) needs about"),
    (["learn", "--n-basis", "10000"], "n_basis (basis functions per DoF) must be an integer in [2, 1000], got 10000"),
    (["learn", "--method", "dereps", "--n-basis", "900"], "n_basis = 900 (12600 weights for 2 arms, K = 100) needs about 7.12 GiB of memory; the limit is 4 GiB: lower n_basis"),
    (["learn", "--n-demos", "100000000"], "n_demos must be an integer in [2, 10000], got 100000000"),
    (["demos", "--n", "100000000"], "n_demos must be an integer in [2, 10000], got 100000000"),
    (["bench", "--seeds", "1000000000"], "seeds must be <= 10000, got 1000000000"),
    (["bench", "--rollouts", "1000000000"], "rollouts (K) must be an integer in [2, 100000]"),
    (["learn", "--demos", "FILE:fifo_demos"], "fifo.npz: is a FIFO; demonstrations are read from regular files only"),
    (["learn", "--demos", "FILE:zero_csv"], "demo_001.csv: is a device; demonstrations are read from regular files only"),
    (["learn", "--task-file", "FILE:fifo_task"], "fifo.toml' is not a regular file"),
    (["learn", "--task-file", "FILE:hold_1e9"], "hold.toml: demonstrator: 30 demonstrations of 1e+09 s"),
    (["learn", "--task-file", "FILE:dt_1e-9"], "dt.toml: demonstrator: 30 demonstrations of 5 s (to the end of the last key's hold) sampled every dt = 1e-09 s"),
    (["learn", "--task-file", "FILE:int_beyond_int64"], "bigint.toml: task.n_steps = 1180591620717411303424 is out of range [10, 10000]"),
    (["learn", "--task-file", "FILE:huge_pos"], "huge.toml: targets[0].pos has an entry beyond +-1000"),
    (["learn", "--task-file", "FILE:deep"], "deep.toml: not valid TOML: nested too deeply"),
    (["learn", "--demos", "FILE:huge_demo_pos"], "huge_demo_pos.npz: demo 0: position beyond +-1000 m at step 3"),
    (["learn", "--demos", "FILE:two_steps"], "two_steps.npz: demonstration(s) 0 (2), 1 (2), 2 (2) have fewer than 10 samples"),
]


def _args(args: list[str], files: dict[str, Path], tmp: Path) -> list[str]:
    out = []
    for a in args:
        if a.startswith("FILE:"):
            name = a[5:]
            a = str(files.get(name, tmp / name))
        out.append(a)
    if args[0] in ("learn", "bench", "demos") and "--out" not in args:
        out += ["--out", str(tmp / ("out.npz" if args[0] == "demos" else "out"))]
    if args[0] == "learn" and "--backend" not in args:
        out += ["--backend", "kinematic"]
    if args[0] in ("learn", "bench") and "--max-updates" not in args:
        out += ["--max-updates", "1"]  # should an input be accepted, the test stays short
    return out


@pytest.mark.parametrize(("args", "expect"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_exits_2_with_one_line(args, expect, files, tmp_path: Path) -> None:
    r = invoke(*_args(args, files, tmp_path))
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert expect in lines[0]
    assert "Traceback" not in r.output and r.stdout == ""
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_an_output_dir_with_another_run_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["learn", "--backend", "kinematic", "--max-updates", "1", "--rollouts", "8",
            "--no-figures", "--out", str(out)]
    assert invoke(*args).exit_code == 0
    r = invoke(*args[:-2], "--seed", "1", "--out", str(out))
    assert r.exit_code == 2
    assert r.stderr.strip() == (f"error: output directory {out} already holds files (another run?); "
                                "pass --resume to continue it or --force to overwrite it")
    assert invoke(*args, "--force", "--seed", "1").exit_code == 0
    r = invoke(*args, "--resume", "--seed", "1")  # finished: resuming only rewrites the outputs
    assert r.exit_code == 0 and "updates: 1" in r.stdout


def test_usage_errors_exit_2_without_traceback() -> None:
    r = runner.invoke(app, ["learn", "--seed", "abc"])
    assert r.exit_code == 2 and "Traceback" not in r.output and "--seed" in r.output
    r = runner.invoke(app, ["frobnicate"])
    assert r.exit_code == 2 and "Traceback" not in r.output


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dereps.cli", *args], capture_output=True,
                          text=True, timeout=120)


def test_real_process_one_line_and_debug_traceback(tmp_path: Path) -> None:
    args = ["learn", "--backend", "kinematic", "--rollouts", "1", "--out", str(tmp_path / "o")]
    r = _cli(*args)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == "error: rollouts (K) must be an integer >= 2, got 1\n"
    r = _cli("--debug", *args)
    assert r.returncode != 0 and "Traceback (most recent call last)" in r.stderr
    assert "ConfigError: rollouts (K) must be an integer >= 2, got 1" in r.stderr


def test_messages_never_span_lines(capsys) -> None:
    """Multi-line exception text is folded into one line."""
    from typer import Exit

    from dereps.cli import _fail
    from dereps.errors import ConfigError

    with pytest.raises(Exit) as info:
        _fail(ConfigError("first\n  second"))
    assert info.value.exit_code == 2
    assert capsys.readouterr().err == "error: first second\n"


def test_control_characters_of_a_path_are_escaped_in_the_message(tmp_path: Path) -> None:
    """A file name is the user's text: its escape codes must not reach the terminal."""
    evil = tmp_path / "x\x1b[2Jy.npz"
    r = invoke("learn", "--backend", "kinematic", "--demos", str(evil), "--out", str(tmp_path / "o"))
    assert r.exit_code == 2
    assert "\x1b" not in r.stderr and "x\\x1b[2Jy.npz: no such file or directory" in r.stderr
