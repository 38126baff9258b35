"""Tests of :mod:`dereps.demos.frames`: base-frame demonstrations and the key-point check."""

from __future__ import annotations

import numpy as np
import pytest

from dereps.demos import Demonstration
from dereps.demos.frames import key_points, key_warnings, to_world
from dereps.learn import LearnConfig, build_skill
from dereps.robots import Rig
from dereps.tasks.spec import load_task, parse_task


def _random_demos(rng: np.random.Generator, A: int, n: int = 3) -> list[Demonstration]:
    out = []
    for _ in range(n):
        T = 20
        p = rng.normal(0.4, 0.1, size=(T, A, 3))
        q = rng.normal(size=(T, A, 4))
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        out.append(Demonstration.from_arrays(np.linspace(0, 2, T), np.concatenate([p, q], -1)))
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_base_frame_poses_round_trip_through_the_rig(seed: int) -> None:
    """World -> each arm's base frame (Rig.to_arm_frames) -> to_world is the identity."""
    rng = np.random.default_rng(seed)
    rig = Rig.space(3, base_quat=[0.9, 0.1, -0.3, 0.2])  # tilted, arms all differently mounted
    world = _random_demos(rng, 3)
    base = []
    for d in world:
        p, q = rig.to_arm_frames(d.poses[..., :3], d.poses[..., 3:])
        base.append(Demonstration.from_arrays(d.time, np.concatenate([p, q], -1)))
    back = to_world(base, rig)
    for a, b in zip(world, back, strict=True):
        np.testing.assert_allclose(b.poses[..., :3], a.poses[..., :3], atol=1e-12)
        dots = np.abs(np.sum(b.poses[..., 3:] * a.poses[..., 3:], axis=-1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-12)
        np.testing.assert_array_equal(b.time, a.time)


def test_the_tasks_own_demonstrations_fit_and_another_tasks_do_not() -> None:
    """Synthetic demonstrations fit their task; the assembly's, given to the grasp, are
    reported with the arm, the instant and the distance."""
    _, _, demos, _ = build_skill(LearnConfig(task="assembly", backend="kinematic", n_demos=6))
    assembly, grasp = load_task("assembly"), load_task("grasp")
    assert key_warnings(assembly, demos, 0.05) == []
    notes = key_warnings(grasp, demos, 0.05)
    assert len(notes) == 2  # one per arm: the grasp point coincides with the grasp target
    assert "arm 0 at t = 2 s" in notes[0] and "arm 1 at t = 2 s" in notes[1]
    d = float(notes[0].split(" is ")[1].split(" m from")[0])
    # the assembly's arm 0 grips at (0.45, 0.25, 0.12), the grasp target is (0.50, 0.17, 0.12)
    assert d == pytest.approx(np.hypot(0.05, 0.08), abs=0.02)
    # a generous bound accepts them
    assert key_warnings(grasp, demos, 0.5) == []


def test_key_points_list_targets_and_grasp_points_in_the_world() -> None:
    task = load_task("assembly")
    pts = key_points(task)
    grasps = [p for p in pts if p[0].startswith("grasp")]
    assert [g[1] for g in grasps] == [0, 1]
    np.testing.assert_allclose(grasps[0][3], [0.45, 0.25, 0.12], atol=1e-12)  # groove + point
    assert {p[2] for p in pts} == {2.0, 4.4}


def test_demonstrations_in_the_base_frame_learn_the_same_skill(tmp_path) -> None:
    """The same demonstrations, saved per arm base, give the same ProMP with frame = "base"."""
    import tomllib
    from importlib import resources

    from dereps.demos import save_demonstrations

    cfg = LearnConfig(task="assembly", backend="kinematic", n_demos=6)
    skill, promp, demos, _ = build_skill(cfg)
    rig = skill.backend.rig
    base = []
    for d in demos:
        p, q = rig.to_arm_frames(d.poses[..., :3], d.poses[..., 3:])
        base.append(Demonstration.from_arrays(d.time, np.concatenate([p, q], -1)))
    save_demonstrations(base, tmp_path / "base.npz")
    text = resources.files("dereps.tasks").joinpath("assembly.toml").read_text()
    data = tomllib.loads(text)
    data["demonstrations"] = {"frame": "base"}
    task = parse_task(data)
    assert task.timing.frame == "base"
    cfg2 = LearnConfig(task="assembly", backend="kinematic", demos=str(tmp_path / "base.npz"))
    _, promp2, _, _ = build_skill(cfg2, task=task)
    np.testing.assert_allclose(promp2.mean, promp.mean, atol=1e-9)
