"""The run directory: checks, clearing, deferred interrupts and the output files.

Nothing the user owns is lost: a directory holding another run is refused
unless ``--resume`` or ``--force`` says what to do with it, ``--force``
deletes only the names dereps writes, and ``summary.json`` is written last
(its presence means every other output is complete).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from dereps.atomic import (
    atomic_write_bytes,
    atomic_write_text,
    npz_bytes,
    remove_temporaries,
)
from dereps.checkpoint import previous_path
from dereps.demos.demonstration import Demonstration
from dereps.errors import (
    CheckpointError,
    ConfigError,
    OutputDirError,
)
from dereps.learn.config import LearnConfig
from dereps.learn.evaluate import describe_error
from dereps.learn.result import LearnResult
from dereps.promp import ProMP
from dereps.search import Optimizer
from dereps.sim.rollout import Rollout
from dereps.skill import Skill

__all__ = ["OUTPUT_FILES", "check_out_dir", "clear_run", "remove_stale_temporaries",
           "interrupts_deferred", "csv_text", "write_outputs", "task_file_path"]


#: Files of a run directory (``figures/`` holds the figures).
OUTPUT_FILES = ("summary.json", "history.csv", "policy.npz", "trajectory.npz", "demos.npz",
                "checkpoint.npz", "checkpoint.prev.npz")


def csv_text(header: Sequence[str], rows: Sequence[Sequence[float]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([repr(float(x)) for x in r])
    return buf.getvalue()


def _visible(out: Path) -> list[Path]:
    """Entries of ``out`` other than dot files (locks, temporary files)."""
    return [p for p in out.iterdir() if not p.name.startswith(".")]


def check_out_dir(out: Path, resume: bool, force: bool) -> None:
    """Refuse an output directory that holds another run (read only: writes nothing)."""
    if resume and force:
        raise ConfigError("--resume continues the run in the output directory and --force "
                          "overwrites it; pass one of them")
    if out.is_symlink() and not out.exists():
        import os

        raise OutputDirError(f"output directory {out} is a symbolic link to a missing "
                             f"{os.readlink(out)!r}; remove it or choose another --out")
    if out.exists() and not out.is_dir():
        raise OutputDirError(f"output directory {out} exists and is not a directory")
    figdir = out / "figures"
    if figdir.is_symlink() or (figdir.exists() and not figdir.is_dir()):
        raise OutputDirError(
            f"{figdir} is {'a symbolic link' if figdir.is_symlink() else 'not a directory'}; "
            "dereps writes its figures there and does not follow links out of the output "
            "directory (remove it or choose another --out)"
        )
    ckpt = out / "checkpoint.npz"
    if resume:
        if not ckpt.is_file() and not previous_path(ckpt).is_file():
            raise CheckpointError(
                f"cannot resume: {out} holds no checkpoint (checkpoint.npz); "
                "start the run without --resume"
            )
        return
    if out.is_dir() and _visible(out) and not force:
        raise OutputDirError(
            f"output directory {out} already holds files (another run?); "
            "pass --resume to continue it or --force to overwrite it"
        )


def clear_run(out: Path) -> None:
    """Delete the files of a previous run in ``out``: only the names dereps writes.

    The user's own files (in ``out`` or ``out/figures``) are kept, and a
    ``figures`` link is never followed (:func:`check_out_dir` refuses one).
    """
    from dereps.plots import is_figure_name

    for name in OUTPUT_FILES:
        (out / name).unlink(missing_ok=True)
    figdir = out / "figures"
    if figdir.is_dir() and not figdir.is_symlink():
        for f in figdir.iterdir():
            if is_figure_name(f.name) and (f.is_symlink() or not f.is_dir()):
                f.unlink(missing_ok=True)
        remove_stale_temporaries(out)
        with contextlib.suppress(OSError):
            figdir.rmdir()  # only if empty: never delete a user's files


def remove_stale_temporaries(out: Path) -> None:
    """Temporaries of dereps' own files left by a process killed in an atomic write."""
    from dereps.plots import is_figure_name

    remove_temporaries(out, OUTPUT_FILES.__contains__)
    remove_temporaries(out / "figures", is_figure_name)


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM while a checkpoint is written; delivered right after.

    The files are atomic anyway; this keeps ``checkpoint.npz`` and
    ``history.csv`` of the same update together when Ctrl-C arrives.
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def task_file_path(task: str) -> str | None:
    """The absolute path of the task file ``task`` names (None: a built-in task).

    A run directory is the user's output: the absolute path (not resolved
    through links) says which file a relative ``--task`` named, whatever
    directory the run is read back from.
    """
    import os

    p = Path(task)
    if p.suffix == ".toml" or p.exists():
        return os.path.abspath(p)
    return None


def write_outputs(out: Path, config: LearnConfig, skill: Skill, demo_promp: ProMP,
                   demos: Sequence[Demonstration], search: Optimizer, header: list[str],
                   rows: list[list[float]], result: LearnResult, figures: bool, *,
                   task_sha256: str | None = None, demos_sha256: str | None = None,
                   rollout: Rollout | None = None) -> None:
    """Write a finished run's files, ``summary.json`` last.

    ``rollout`` is the final mean's rollout when the caller has it (the
    loop does, for the joint-limit report): it is not run again.

    ``summary.json`` records, besides the result and the config, what the
    run learned from: ``task_sha256`` (:func:`dereps.tasks.spec.task_digest`
    of the task file's bytes), ``task_file`` (the task file's absolute path;
    None for a built-in task) and ``demos_sha256``
    (:func:`dereps.learn.build.demos_digest` of the demonstrations, those of
    ``demos.npz``); :func:`dereps.run.load_run` checks them.
    """
    from dereps.demos.io import save_demonstrations

    promp = skill.promp
    atomic_write_text(out / "history.csv", csv_text(header, rows))  # also after a resume
    atomic_write_bytes(out / "policy.npz", npz_bytes({
        "mean": search.mean, "cov": search.distribution.cov,
        "dof_names": np.array(promp.layout.names), "n_basis": np.array(promp.n_basis),
        "basis_width": np.array(promp.basis.h), "basis_margin": np.array(promp.basis.margin),
        "duration": np.array(skill.task.duration),
    }))
    cmd = skill.command(search.mean[None])
    ro = skill.rollout(search.mean[None]) if rollout is None else rollout
    atomic_write_bytes(out / "trajectory.npz", npz_bytes({
        "time": cmd.time, "command_pos": cmd.pos[0], "command_quat": cmd.quat[0],
        "ee_pos": ro.ee_pos[0], "ee_quat": ro.ee_quat[0], "joint_pos": ro.joint_pos[0],
        "object_pos": ro.object_pos[0], "object_quat": ro.object_quat[0],
        "object_names": np.array(ro.object_names), "base_pos": ro.base_pos[0],
        "base_quat": ro.base_quat[0],
    }))
    save_demonstrations(demos, out / "demos.npz")
    if figures:
        try:
            from dereps import plots

            plots.learning_figures(out, skill, demo_promp, demos, search.mean, header, rows,
                                   rollout=ro)
        except ImportError as exc:  # matplotlib is an extra
            sys.stderr.write(f"warning: figures skipped ({describe_error(exc)})\n")
    summary = result.to_json()
    summary["config"] = config.to_json()
    summary["task_file"] = task_file_path(config.task)
    summary["task_sha256"] = task_sha256
    summary["demos_sha256"] = demos_sha256
    # Last: a summary.json means every other output of the run is complete.
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
