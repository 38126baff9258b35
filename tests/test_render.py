"""``dereps render`` of a damaged run directory: one line and exit 2, never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dereps.atomic import npz_bytes
from dereps.cli import app

CONFIG = {"task": "assembly", "backend": "kinematic", "n_basis": 30}


@pytest.mark.parametrize(("summary", "match"), [
    ([1, 2], "summary.json was not written by dereps learn (its content is a JSON list, not an object)"),
    ("text", "its content is a JSON str"),
    ({"config": "assembly"}, "its config is a JSON str, not an object"),
    ({"config": [1]}, "its config is a JSON list"),
    ({}, "its config is a JSON NoneType"),
    ({"config": {"task": "assembly"}}, "its config lacks backend, n_basis"),
    ({"config": {**CONFIG, "rollouts": "many"}}, "rollouts must be an integer, got 'many'"),
    ({"config": {**CONFIG, "revisit": "yes"}}, "revisit must be true or false, got 'yes'"),
    ({"config": {**CONFIG, "demos": 5}}, "demos must be a string, got 5"),
    ({"config": {**CONFIG, "backend": {"a": 1}}}, "backend must be a string"),
])
def test_a_malformed_summary_is_one_line(tmp_path: Path, summary, match: str) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps(summary))
    (run / "policy.npz").write_bytes(npz_bytes({"mean": np.zeros(420), "cov": np.eye(420)}))
    r = CliRunner().invoke(app, ["render", str(run)], catch_exceptions=False)
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], r.stderr
    assert sorted(p.name for p in run.iterdir()) == ["policy.npz", "summary.json"]


# ------------------------------------------------------------ close-up of the parts
def test_the_closeup_camera_frames_every_sphere() -> None:
    pytest.importorskip("mujoco")
    from dereps.errors import InvalidInputError
    from dereps.sim.mujoco.render import closeup_camera

    cam = closeup_camera([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]], [0.25, 0.0], fovy=60.0, margin=1.0)
    assert cam["lookat"].tolist() == [0.25, 0.0, 0.0]
    assert cam["distance"] == pytest.approx(1.0, rel=1e-12)  # reach 0.5 / sin(30 deg)
    assert (cam["azimuth"], cam["elevation"]) == (150.0, -20.0)
    assert closeup_camera([[1.0, 2.0, 3.0]], min_distance=0.15)["distance"] == 0.15
    with pytest.raises(InvalidInputError, match=r"shape \(N, 3\)"):
        closeup_camera(np.zeros((0, 3)))
    with pytest.raises(InvalidInputError, match="radii"):
        closeup_camera([[0.0, 0.0, 0.0]], -1.0)


@pytest.fixture(scope="module")
def assembly_skill():
    """The built-in assembly on MuJoCo (its LfD mean is rolled out once, below)."""
    pytest.importorskip("mujoco")
    from dereps.learn import LearnConfig
    from dereps.learn.build import build_skill

    skill = build_skill(LearnConfig(task="assembly", backend="mujoco", threads=1))[0]
    yield skill
    skill.backend.close()


def test_translucent_arms_changes_only_the_arms_of_a_copy(assembly_skill) -> None:
    from dereps.sim.mujoco.render import translucent_arms

    model = assembly_skill.backend.render_model
    before = model.geom_rgba.copy()
    thin = translucent_arms(model, 0.25)
    np.testing.assert_array_equal(model.geom_rgba, before)  # the backend's model is untouched
    arm = np.array([model.body(int(b)).name.startswith(("arm0/", "arm1/")) for b in model.geom_bodyid])
    assert arm.sum() > 10 and (~arm).sum() > 3
    assert np.all(thin.geom_rgba[arm, 3] <= 0.25)
    np.testing.assert_array_equal(thin.geom_rgba[~arm], before[~arm])


def test_a_closeup_at_t2_shows_the_parts(assembly_skill, tmp_path: Path) -> None:
    from dereps.errors import BackendError
    from dereps.sim.mujoco.render import render_closeup, save_png

    ro = assembly_skill.rollout(assembly_skill.promp.mean[None])
    t2 = assembly_skill.task.key_times()[-1]
    try:
        img = render_closeup(assembly_skill.backend, ro, t2, width=160, height=120)
    except BackendError as exc:  # no EGL/OSMesa on this machine
        pytest.skip(f"off-screen rendering unavailable: {exc}")
    assert img.shape == (120, 160, 3) and img.std() > 10.0
    assert save_png(img, tmp_path / "closeup_t4.40s.png").stat().st_size > 1000
