"""Timing: how recordings are put on the task's time axis (stretch or trim idle ends),
the duration-ratio check, the [demonstrations] table, and the figure's time axis."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dereps.demos import Demonstration, DemonstratorConfig, demonstrate
from dereps.demos.timing import apply_timing, check_durations, task_time, trim_idle
from dereps.errors import DemonstrationError, TaskFileError
from dereps.learn import LearnConfig, build_skill
from dereps.promp import GaussianBasis, ProMP
from dereps.tasks.spec import load_task

from ..own_data import T1, recordings, write_task
from .builders import make_keys

DT = 0.01


def moving_demo(seed: int = 0) -> Demonstration:
    """A demonstration that moves from its first to its last sample (holds removed)."""
    keys = [k.__class__(time=k.time, pos=k.pos, quat=k.quat, hold=0.0) for k in make_keys()]
    return demonstrate(keys, np.random.default_rng(seed), DemonstratorConfig(n_demos=2, dt=DT))[0]


def pad(d: Demonstration, before: int, after: int, t0: float) -> Demonstration:
    """``d`` with ``before``/``after`` idle samples at its ends and its clock starting at ``t0``."""
    poses = np.concatenate([np.repeat(d.poses[:1], before, 0), d.poses,
                            np.repeat(d.poses[-1:], after, 0)])
    t = d.time - d.time[0]
    time = np.concatenate([-DT * np.arange(before, 0, -1), t, t[-1] + DT * np.arange(1, after + 1)])
    return Demonstration.from_arrays(t0 + time, poses)


def test_trimming_removes_idle_ends_whatever_their_length() -> None:
    rng = np.random.default_rng(3)
    base = trim_idle(moving_demo(), 0.01)
    assert base.n_steps >= moving_demo().n_steps - 10  # minimum jerk: only its slowest 0.1 s go
    for _ in range(10):
        before, after = rng.integers(0, 150, size=2)
        padded = pad(base, int(before), int(after), rng.uniform(0, 1e9))
        cut = trim_idle(padded, 0.01)
        assert cut.poses.tobytes() == base.poses.tobytes()
        np.testing.assert_allclose(np.diff(cut.time), np.diff(base.time), atol=1e-6)
        assert trim_idle(cut, 0.01) is cut  # trimming a trimmed recording changes nothing


def test_stretching_shifts_the_moves_and_trimming_puts_them_back() -> None:
    base = trim_idle(moving_demo(), 0.01)
    g = base.n_steps // 3  # some instant of the move
    padded = pad(base, 100, 20, 5.0)
    stretched = task_time(padded, 4.0)[100 + g]
    trimmed = task_time(trim_idle(padded, 0.01), 4.0)[g]
    assert trimmed == pytest.approx(task_time(base, 4.0)[g], abs=1e-9)
    assert abs(stretched - trimmed) > 0.2  # s: idle ends put the instant elsewhere


def test_a_recording_that_never_moves_is_refused() -> None:
    d = moving_demo()
    still = Demonstration.from_arrays(d.time, np.repeat(d.poses[:1], d.n_steps, 0))
    with pytest.raises(DemonstrationError, match=r"demonstration 4 never moves faster than .*0.01 m/s"):
        trim_idle(still, 0.01, index=4)


def test_durations_that_differ_too_much_are_refused_naming_both() -> None:
    d = moving_demo()
    long = Demonstration.from_arrays(d.time * 2.5, d.poses)
    check_durations([d, long], 2.5 + 1e-9)
    with pytest.raises(DemonstrationError, match=r"factor 2\.5: demonstration 1 lasts .* demonstration 0"):
        check_durations([d, long], 2.0)
    with pytest.raises(DemonstrationError, match="timing = \"trim\""):
        apply_timing([d, long], "stretch", 0.01, 2.0)


def test_the_demonstrations_table_is_parsed_strictly(tmp_path: Path) -> None:
    assert load_task(write_task(tmp_path / "a.toml")).timing.timing == "stretch"
    t = load_task(write_task(tmp_path / "b.toml", extra='[demonstrations]\ntiming = "trim"\n'
                             "idle_speed = 0.02\nmax_duration_ratio = 1.5\n"))
    assert (t.timing.timing, t.timing.idle_speed, t.timing.max_duration_ratio) == ("trim", 0.02, 1.5)
    for extra, match in (('timing = "cut"', "valid values are: stretch, trim"),
                         ("idle_speed = 0.02", "timing = 'trim' only"),
                         ("max_duration_ratio = 0.5", "max_duration_ratio"),
                         ("speed = 1", "unknown key 'demonstrations.speed'")):
        with pytest.raises(TaskFileError, match=match):
            load_task(write_task(tmp_path / "c.toml", extra=f"[demonstrations]\n{extra}\n"))


def test_a_run_uses_the_trimmed_recordings(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    recs = recordings(tmp_path, n=6)
    padded = [pad(Demonstration.from_arrays(d.time - d.time[0], d.poses), int(a), int(b), 100.0)
              for d, (a, b) in zip(recs, rng.integers(0, 120, size=(6, 2)), strict=True)]
    trim = write_task(tmp_path / "trim.toml", extra='[demonstrations]\ntiming = "trim"\n')
    _, _, used, _ = build_skill(LearnConfig(task=str(trim), backend="kinematic"), padded)
    for u, p in zip(used, padded, strict=True):
        assert u.poses.tobytes() == trim_idle(p, 0.01).poses.tobytes()
    # trimmed, the idle padding no longer matters; stretched, it moves the grip instant
    clean = [Demonstration.from_arrays(d.time - d.time[0], d.poses) for d in recs]
    ref = ProMP.fit_poses(apply_timing(clean, "trim", 0.01, 2.0), basis=GaussianBasis(30))
    got = ProMP.fit_poses(used, basis=GaussianBasis(30))
    np.testing.assert_allclose(got.mean, ref.mean, rtol=0, atol=1e-9)
    z = np.linspace(0.0, T1 / load_task(trim).duration, 50)  # up to the grip
    before = ProMP.fit_poses(clean, basis=GaussianBasis(30)).mean_trajectory(z)[0]
    shifted = ProMP.fit_poses(padded, basis=GaussianBasis(30)).mean_trajectory(z)[0]
    assert np.max(np.linalg.norm(shifted[:, :3] - before[:, :3], axis=-1)) > 0.02  # m


def test_the_figure_axis_lines_the_demonstrations_up_with_their_mean(tmp_path: Path) -> None:
    """Recordings on different clocks and of different durations: on ``task_time`` they
    coincide with the ProMP mean, on raw time they would not."""
    base = moving_demo()
    demos = [Demonstration.from_arrays(t0 + s * (base.time - base.time[0]), base.poses)
             for t0, s in ((0.0, 1.0), (1.7e9, 1.3), (42.0, 0.8))]
    duration = 3.0
    promp = ProMP.fit_poses(demos, basis=GaussianBasis(30))
    for d in demos:
        tt = task_time(d, duration)
        assert tt[0] == 0.0 and tt[-1] == duration
        mean, _ = promp.mean_trajectory(tt / duration)
        assert np.max(np.abs(mean[:, :3] - d.poses[:, 0, :3])) < 2e-3
    raw = demos[1].time - demos[1].time[0]
    assert raw[-1] > duration + 0.5  # raw time runs past the task's duration
    pytest.importorskip("matplotlib")
    from dereps.plots import trajectory_figure

    traj = np.zeros((10, 2, 3))
    assert trajectory_figure(tmp_path / "t.png", np.linspace(0, duration, 10), demos, traj, traj,
                             ()).is_file()
