"""Tests of the step-based stepper (dereps.sim.stepper)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from dereps.errors import ConfigError, InvalidInputError
from dereps.rotations import quat_exp, quat_multiply
from dereps.sim.stepper import SteppedTask, TaskStepper, apply_increment, pose_increments
from dereps.tasks.spec import load_task


def smooth_increments(rng: np.random.Generator, G: int, A: int = 2) -> np.ndarray:
    """Random smooth pose increments (G - 1, A, 6): a few mm and mrad per step."""
    t = np.linspace(0.0, 1.0, G - 1)[:, None, None]
    ph = rng.uniform(0, 2 * np.pi, (1, A, 6))
    f = rng.uniform(0.5, 2.0, (1, A, 6))
    amp = np.r_[np.full(3, 0.004), np.full(3, 0.01)]
    return amp * np.sin(2 * np.pi * f * t + ph)


def test_increments_round_trip() -> None:
    rng = np.random.default_rng(4)
    pos = rng.standard_normal((5, 2, 3))
    quat = quat_multiply(quat_exp(0.1 * rng.standard_normal((5, 2, 3))), np.array([0.0, 1, 0, 0]))
    inc = pose_increments(pos, quat)
    p, q = pos[0], quat[0]
    for g in range(4):
        p, q = apply_increment(p, q, inc[g])
        np.testing.assert_allclose(p, pos[g + 1], atol=1e-12)
        np.testing.assert_allclose(np.abs(np.sum(q * quat[g + 1], axis=-1)), 1.0, atol=1e-12)


def test_batched_episodes_do_not_depend_on_each_other() -> None:
    task = load_task("assembly")
    st = TaskStepper(task)
    rng = np.random.default_rng(9)
    inc = np.stack([smooth_increments(rng, task.n_steps) for _ in range(3)], axis=1)  # (G-1, 3, A, 6)
    inc[:, 2, 0, 0] = 0.05  # episode 2 fails (leaves the workspace)
    st.reset(3)
    for g in range(task.n_steps - 1):
        st.step(inc[g])
    batch = st.rollout()
    assert list(batch.failed) == [False, False, True]
    for k in range(2):
        st.reset(1)
        for g in range(task.n_steps - 1):
            st.step(inc[g, k:k + 1])
        one = st.rollout()
        np.testing.assert_array_equal(one.ee_pos[0], batch.ee_pos[k])
        np.testing.assert_array_equal(one.object_pos[0], batch.object_pos[k])


def test_stepper_validation() -> None:
    task = load_task("assembly")
    st = TaskStepper(task)
    with pytest.raises(InvalidInputError):
        st.step(np.zeros((1, 2, 6)))  # before reset
    st.reset(2)
    with pytest.raises(InvalidInputError):
        st.step(np.zeros((3, 2, 6)))
    with pytest.raises(InvalidInputError):
        st.rollout()  # not finished
    with pytest.raises(InvalidInputError):
        st.reset(0)
    for pos in ("x", np.zeros((3, 2, 3)), np.full((2, 3), np.inf)):
        with pytest.raises(InvalidInputError):
            st.reset(2, pos=pos)
    with pytest.raises(ConfigError):
        TaskStepper(task, rot_bound=-1.0)
    with pytest.raises(ConfigError):
        TaskStepper("assembly")  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class _PlainTask:
    """Only what SteppedTask names, copied from a TaskSpec."""

    name: str
    duration: float
    time: Any
    n_arms: int
    rig: Any
    scene: Any


def test_the_stepper_reads_only_the_stepped_task_protocol() -> None:
    task = load_task("grasp")
    plain = _PlainTask(task.name, task.duration, task.time, task.n_arms, task.rig, task.scene)
    assert isinstance(task, SteppedTask) and isinstance(plain, SteppedTask)
    inc = smooth_increments(np.random.default_rng(3), task.n_steps, task.n_arms)[:, None]
    rollouts = []
    for t in (task, plain):
        st = TaskStepper(t)
        st.reset(1)
        for g in range(task.n_steps - 1):
            st.step(inc[g])
        rollouts.append(st.rollout())
    np.testing.assert_array_equal(rollouts[0].ee_pos, rollouts[1].ee_pos)
    np.testing.assert_array_equal(rollouts[0].object_pos, rollouts[1].object_pos)
