"""Tests of a whole DAPG run (dereps.baselines.dapg.run): improvement, bitwise resume,
the benchmark record in the history schema, the benchmark's DAPG runs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dereps import history
from dereps.baselines.dapg import DAPG, DAPGResult, run_dapg
from dereps.bench import _jsonable, run_one, strict_json, summarise
from dereps.errors import ConfigError, InvalidInputError
from dereps.promp import GaussianBasis, ProMP
from dereps.skill import Skill, synthesize_demos
from dereps.tasks.reward import evaluate, metric_names
from dereps.tasks.spec import load_task

from .builders import DEMOS, TASK


@pytest.mark.parametrize("seed", [0, 1])
def test_a_tiny_run_improves_its_return(seed: int) -> None:
    """8 updates of 64 episodes raise the expected return (common random numbers, 64 episodes)."""
    ag = DAPG(TASK, synthesize_demos(TASK, np.random.default_rng(0), 10), rng=np.random.default_rng(seed))
    ag.behavior_clone()

    def expected_return() -> float:
        rng, ag.rng = ag.rng, np.random.default_rng(999)
        _, _, ev, _ = ag.run_episodes(64)
        ag.rng = rng
        return float(ev.rewards.mean())

    before = expected_return()
    for _ in range(8):
        obs, act, ev, _ = ag.run_episodes(64)
        ag.update(obs, act, ev.rewards)
    after = expected_return()
    assert after > before + 0.05 * abs(before)  # measured: +10 % to +30 % on six seeds


def test_same_seed_same_numbers_and_resume_is_bitwise() -> None:
    kw = dict(n_episodes=4, demos=DEMOS)
    a = run_dapg(TASK, seed=5, n_updates=2, **kw)
    b = run_dapg(TASK, seed=5, n_updates=2, **kw)
    c = run_dapg(TASK, seed=6, n_updates=2, **kw)
    np.testing.assert_array_equal(a.mean_reward, b.mean_reward)
    np.testing.assert_array_equal(a.sample_return_mean, b.sample_return_mean)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    for k in a.state:
        np.testing.assert_array_equal(a.state[k], b.state[k])
    assert not np.array_equal(a.sample_return_mean, c.sample_return_mean)
    # one update, then one more from the checkpoint == two updates
    first = run_dapg(TASK, seed=5, n_updates=1, **kw)
    rest = run_dapg(TASK, seed=5, n_updates=1, state=first.state, **kw)
    assert rest.first_update == 1
    np.testing.assert_array_equal(rest.mean_reward, a.mean_reward[1:])
    np.testing.assert_array_equal(rest.trajectory, a.trajectory)
    for k in a.state:
        np.testing.assert_array_equal(rest.state[k], a.state[k])


def test_the_record_is_the_result_in_the_history_schema() -> None:
    res = run_dapg(TASK, seed=0, n_updates=2, n_episodes=4, demos=DEMOS)
    assert isinstance(res, DAPGResult)
    rec = res.to_record(TASK)
    assert (rec["method"], rec["updates"], rec["rollouts"]) == ("dapg", 2, 2 * 4 + 3)
    h = rec["history"]
    assert h["header"] == history.header(history.DAPG_COLUMNS, metric_names(TASK))
    rows = np.array(h["rows"])
    col = {c: rows[:, i] for i, c in enumerate(h["header"])}
    np.testing.assert_array_equal(col["update"], [0, 1, 2])
    np.testing.assert_array_equal(col["rollouts"], [1, 1 + 5, 1 + 2 * 5])
    np.testing.assert_array_equal(col["mean_reward"], res.mean_reward)
    np.testing.assert_array_equal(col["success"], res.mean_success.astype(float))
    for c, key in (("sample_reward_mean", "sample_return_mean"), ("sample_reward_ci95",
                   "sample_return_ci95"), ("sample_reward_max", "sample_return_max"),
                   ("kl", "kl"), ("alpha", "alpha"), ("vf_error_after", "vf_error_after")):
        assert np.isnan(col[c][0])
        np.testing.assert_array_equal(col[c][1:], [d[key] for d in res.diagnostics])
    for m in metric_names(TASK):
        np.testing.assert_array_equal(col[m], [mm[m] for mm in res.mean_metrics])
    assert rec["metrics"] == res.mean_metrics[-1] and rec["reward"] == res.mean_reward[-1]
    assert rec["max_kl"] == max(d["kl"] for d in res.diagnostics)
    # the "LfD" trajectory is the commanded mean of the demonstrations' ProMP (as REPS starts from)
    promp = ProMP.fit_poses(DEMOS, basis=GaussianBasis(30))
    lfd = Skill(TASK, promp, backend=None).command(promp.mean[None]).pos[0]
    np.testing.assert_array_equal(rec["initial_trajectory"], lfd)
    np.testing.assert_array_equal(rec["bc_trajectory"], res.initial_trajectory)
    # summarised like the REPS runs once through the benchmark's JSON converter
    text = json.dumps(rec, default=lambda x: x.tolist() if isinstance(x, np.ndarray) else x.item())
    s = summarise([json.loads(text)], max_updates=2)
    assert s["success_rate"] == float(res.mean_success[-1])
    assert s["shape_distance_median"] == rec["shape"]["shape_distance_m"]
    with pytest.raises(InvalidInputError):
        res.to_record(load_task("grasp"))


def test_the_benchmark_runs_dapg_with_its_spec() -> None:
    spec = {"method": "dapg", "task": "assembly", "backend": "kinematic", "seed": 3,
            "max_updates": 1, "rollouts": 3, "kl_bound": 0.5}
    rec = run_one(spec)
    task = load_task("assembly")
    res = run_dapg(task, seed=3, n_updates=1, n_episodes=3, stop_at_threshold=True)
    want = strict_json(json.loads(json.dumps(res.to_record(task), default=_jsonable)))
    timing = {"wall_s", "time_per_update_s"}
    assert {k: v for k, v in rec.items() if k not in timing} == {
        k: v for k, v in want.items() if k not in timing}
    with pytest.raises(ConfigError, match="kinematic"):
        run_one(dict(spec, backend="mujoco"))


def test_final_reward_is_the_evaluation_of_the_final_policy() -> None:
    res = run_dapg(TASK, seed=1, n_updates=1, n_episodes=3, demos=DEMOS)
    ag = DAPG(TASK, DEMOS, rng=np.random.default_rng(0))
    ag.set_state(res.state)
    _, _, ev, ro = ag.run_episodes(1, deterministic=True)
    assert float(ev.rewards[0]) == res.final_reward
    assert float(evaluate(TASK, ro).rewards[0]) == res.final_reward
    np.testing.assert_array_equal(ro.info["command_pos"][0], res.trajectory)


def test_validation() -> None:
    for kw in ({"seed": -1}, {"n_updates": -1}, {"n_episodes": 1}, {"seed": 1.5}):
        args = {"seed": 0, "n_updates": 0, **kw}
        with pytest.raises(ConfigError):
            run_dapg(TASK, demos=DEMOS, **args)  # type: ignore[arg-type]
