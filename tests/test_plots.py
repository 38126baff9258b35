"""Figures of a run and of a benchmark: pure helpers exactly, files exist and are not blank."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from dereps.plots import (
    box_corners,
    is_figure_name,
    key_instants,
    rotation_from_start,
    spans_decades,
    threshold_label,
    update_ticks,
)
from dereps.plots_bench import BENCH_FIGURES, success_rate_at
from dereps.tasks.spec import load_task

pytest.importorskip("matplotlib")


def _image(path: Path) -> np.ndarray:
    import imageio.v3 as iio

    return np.asarray(iio.imread(path))[..., :3]


def _not_blank(path: Path, size: tuple[int, int] | None = None) -> None:
    assert path.is_file() and path.stat().st_size > 5000, path
    img = _image(path)
    if size is not None:
        assert img.shape[:2] == size, (path, img.shape)
    assert img.std() > 5.0 and len(np.unique(img.reshape(-1, 3), axis=0)) > 20, path


# ------------------------------------------------------------------ helpers
def test_update_ticks_are_integers_of_a_1_2_5_step() -> None:
    assert update_ticks(0) == [0]
    assert update_ticks(3) == [0, 1, 2, 3]
    assert update_ticks(7) == [0, 1, 2, 3, 4, 5, 6, 7]
    assert update_ticks(8) == [0, 2, 4, 6, 8]
    assert update_ticks(12) == [0, 2, 4, 6, 8, 10, 12]
    assert update_ticks(300) == [0, 50, 100, 150, 200, 250, 300]
    assert update_ticks(1001) == [0, 200, 400, 600, 800, 1000]
    assert update_ticks(10, max_ticks=3) == [0, 5, 10]
    with pytest.raises(ValueError, match="last >= 0"):
        update_ticks(-1)


def test_threshold_labels_name_the_metric_value_and_unit() -> None:
    assert threshold_label("dock_error_m", 0.002) == "dock_error_m \u2264 0.002 m"
    assert threshold_label("object_angle_rad", 0.0512345) == "object_angle_rad \u2264 0.0512 rad"
    assert threshold_label("joint_speed_usage", 0.9) == "joint_speed_usage \u2264 0.9"
    assert threshold_label(["part_fit_m", "dock_error_m"], 1e-3) == "part_fit_m, dock_error_m \u2264 0.001 m"
    assert threshold_label(["part_fit_m", "angle_rad"], 1e-3) == "part_fit_m, angle_rad \u2264 0.001"


def test_a_log_axis_only_where_the_values_span_a_decade() -> None:
    assert spans_decades([1e-3, 1e-2])
    assert not spans_decades([1e-3, 9e-3])
    assert spans_decades([0.0, 1e-3, 5e-2, np.nan])  # zeros and NaN ignored
    assert not spans_decades([0.0, 1.0]) and not spans_decades([])
    assert not spans_decades([-5.0, 1.0])


def test_the_key_instants_of_the_builtin_tasks() -> None:
    assert key_instants(load_task("assembly")) == [(2.0, "t1 grasp, grip"), (4.4, "t2 dock")]
    g = SimpleNamespace(time=1.0)
    task = SimpleNamespace(scene=SimpleNamespace(grasps=(g, g)),
                           targets=(SimpleNamespace(time=3.0, label="dock"),
                                    SimpleNamespace(time=1.0, label="grip")))
    assert key_instants(task) == [(1.0, "t1 grasp, grip"), (3.0, "t2 dock")]


def test_rotation_from_start_and_box_corners() -> None:
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    q = np.array([[1.0, 0, 0, 0], [c, 0, 0, s], [-1.0, 0, 0, 0]])  # 0, 90 deg about z, 0 (sign)
    np.testing.assert_allclose(rotation_from_start(q), [0.0, math.pi / 2, 0.0], atol=1e-12)
    assert rotation_from_start(np.tile(q[:, None], (1, 2, 1))).shape == (3, 2)
    corners = box_corners([1.0, 0.0, 0.0], [1.0, 0, 0, 0], [0.0, 0.5, 0.0], [0.5, 0.25, 0.125])
    assert corners.tolist()[0] == [0.5, 0.25, -0.125] and corners.tolist()[7] == [1.5, 0.75, 0.125]
    rotated = box_corners([0.0, 0.0, 0.0], [c, 0, 0, s], [0.0, 0.0, 0.0], [1.0, 0.5, 0.25])
    np.testing.assert_allclose(rotated[7], [-0.5, 1.0, 0.25], atol=1e-12)


def test_success_rate_counts_runs_within_each_rollout_count() -> None:
    assert success_rate_at([10, None, 30, 20], np.array([0, 10, 15, 30])).tolist() == [0.0, 0.25, 0.25, 0.75]
    assert success_rate_at([], np.array([1.0, 2.0])).tolist() == [0.0, 0.0]


def test_figure_names_that_force_may_delete() -> None:
    for name in ("reward.png", "metrics.png", "trajectories.png", "skill.png",
                 "skill_t2.00s.png", "closeup_t4.40s.png"):
        assert is_figure_name(name), name
    for name in ("closeup.png", "skill_t2s.png", "mine.png", "reward.png.bak", "closeup_t1.5s.png"):
        assert not is_figure_name(name), name
    assert {"fig_cost.png", "fig_success.png", "fig_metrics.png", "rollouts.png"} <= set(BENCH_FIGURES)


# ------------------------------------------------------------------ figures
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    from dereps.learn import LearnConfig, learn

    out = tmp_path_factory.mktemp("plots") / "run"
    learn(LearnConfig(task="assembly", backend="kinematic", max_updates=3, rollouts=10,
                      stop_at_threshold=False, seed=0), out, figures=True)
    return out


def test_a_kinematic_run_writes_readable_figures_and_a_skill_picture(tiny_run: Path) -> None:
    figs = tiny_run / "figures"
    assert sorted(p.name for p in figs.iterdir()) == ["metrics.png", "reward.png", "skill.png",
                                                      "trajectories.png"]
    _not_blank(figs / "reward.png", (420, 720))
    _not_blank(figs / "metrics.png", (456, 960))
    _not_blank(figs / "skill.png", (660, 770))
    traj = _image(figs / "trajectories.png")
    assert traj.shape[0] > traj.shape[1]  # four rows (x, y, z, rotation) of two arms
    _not_blank(figs / "trajectories.png")


def test_the_reward_figure_of_a_grasp_plots_one_minus_reward(tmp_path: Path) -> None:
    from dereps.plots import reward_figure

    header = ["update", "mean_reward", "sample_reward_mean", "sample_reward_ci95"]
    rows = [[0.0, 0.2, float("nan"), float("nan")], [1.0, 0.5, 0.3, 0.4], [2.0, 0.99, 0.9, 0.05]]
    _not_blank(reward_figure(tmp_path / "reward.png", header, rows, "grasp", supremum=1.0), (420, 720))


def test_the_bench_figures_of_methods_without_a_paper_group(tmp_path: Path) -> None:
    """gauss-newton and promp-condition: no paper group, still cost, success and metrics."""
    from dereps.plots_bench import bench_figures

    def record(seed: int, updates: int, reached: int | None) -> dict:
        header = ["update", "rollouts", "mean_reward", "grip_error_m", "dock_error_m"]
        rows = [[u, 1 + 10 * u, -10.0 / (1 + u) ** 3, 1e-2 / (1 + u) ** 2, 1e-2 / (1 + u)]
                for u in range(updates + 1)]
        return {"history": {"header": header, "rows": rows}, "updates_to_threshold": reached,
                "metrics": dict(zip(header[3:], rows[-1][3:], strict=True)),
                "rollouts": rows[-1][1]}

    records = {("gauss-newton", 0): record(0, 3, 3), ("gauss-newton", 1): record(1, 2, 2),
               ("promp-condition", 0): record(0, 0, None), ("promp-condition", 1): record(1, 0, None)}
    results = {"task": "assembly", "task_file": "assembly", "seeds": 2, "max_updates": 5,
               "methods": {
                   "gauss-newton": {"success_rate": 1.0, "runs": [{"updates_to_threshold": 3},
                                                                  {"updates_to_threshold": 2}],
                                    "rollouts_to_threshold": {"values": [31, 21]},
                                    "updates_to_threshold": {"values": [3, 2]}},
                   "promp-condition": {"success_rate": 0.0, "runs": [{"updates_to_threshold": None}] * 2,
                                       "rollouts_to_threshold": {"values": [1, 1]},
                                       "updates_to_threshold": {"values": [5, 5]}}}}
    written = {p.name for p in bench_figures(tmp_path, results, records)}
    assert written == {"rollouts.png", "fig_cost.png", "fig_success.png", "fig_metrics.png"}
    assert written <= set(BENCH_FIGURES)
    for name in written:
        _not_blank(tmp_path / name)
