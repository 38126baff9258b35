"""Off-screen rendering (EGL / llvmpipe): frames show the scene, files are written."""

from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from dereps.errors import BackendError, InvalidInputError, UnknownNameError  # noqa: E402
from dereps.sim.mujoco import Renderer, render_frame, save_png, save_video  # noqa: E402

from ._helpers import grasp_command  # noqa: E402

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def renderer(board_backend):
    try:
        r = Renderer(board_backend.render_model, 320, 240)
    except BackendError as exc:  # no EGL/OSMesa on this machine
        pytest.skip(f"off-screen rendering unavailable: {exc}")
    yield r
    r.close()


def _n_colours(img: np.ndarray) -> int:
    q = (img // 16).reshape(-1, 3).astype(np.int64)
    return len(np.unique(q[:, 0] * 256 + q[:, 1] * 16 + q[:, 2]))


def test_initial_frame_shows_the_scene(board_backend, renderer):
    img = render_frame(board_backend, width=320, height=240, renderer=renderer)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert img.std() > 20.0  # not blank, not uniform
    assert _n_colours(img) > 50
    # the white arms and the yellow board are visible
    assert (img.min(axis=-1) > 200).mean() > 0.01
    for cam in ("front", "side", "top"):
        other = render_frame(board_backend, width=320, height=240, camera=cam, renderer=renderer)
        assert other.std() > 15.0 and not np.array_equal(other, img)


def test_rollout_frames_and_files(board_backend, renderer, dual_rig, tmp_path):
    r = board_backend.execute(grasp_command(dual_rig))
    first = render_frame(board_backend, rollout=r, time=0.0, width=320, height=240, renderer=renderer)
    last = render_frame(board_backend, rollout=r, width=320, height=240, renderer=renderer)
    assert np.abs(first.astype(int) - last.astype(int)).mean() > 1.0  # the arms moved
    png = save_png(last, tmp_path / "frame.png")
    import imageio.v3 as iio

    np.testing.assert_array_equal(iio.imread(png), last)
    gif = save_video(r, 0, tmp_path / "clip.gif", backend=board_backend, fps=1.0,
                     width=160, height=120)
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == 5 and frames.shape[1:3] == (120, 160)


def test_render_errors(board_backend, renderer):
    with pytest.raises(UnknownNameError, match="camera"):
        render_frame(board_backend, width=320, height=240, camera="nope", renderer=renderer)
    with pytest.raises(InvalidInputError, match="qpos"):
        render_frame(board_backend, np.zeros(3), width=320, height=240, renderer=renderer)
    with pytest.raises(InvalidInputError, match="off-screen buffer"):
        Renderer(board_backend.render_model, 5000, 5000)
    with pytest.raises(InvalidInputError, match=r"\.gif or \.mp4"):
        save_video(None, 0, "clip.avi", backend=board_backend)


@pytest.mark.parametrize("name", ["clip.gif", "clip.mp4", "frame.png"])
def test_a_failed_write_keeps_the_previous_file(board_backend, renderer, dual_rig, tmp_path,
                                                monkeypatch, name):
    """Videos and frames go through the atomic writer: a full disk (or a kill) while
    writing leaves the previous file whole and no temporary (they were written in place)."""
    import os

    if name.endswith(".mp4"):
        pytest.importorskip("imageio_ffmpeg")
    r = board_backend.execute(grasp_command(dual_rig))
    path = tmp_path / name

    def write() -> None:
        if name.endswith(".png"):
            save_png(render_frame(board_backend, rollout=r, width=320, height=240,
                                  renderer=renderer), path)
        else:
            save_video(r, 0, path, backend=board_backend, fps=1.0, width=160, height=120)

    path.write_bytes(b"the previous file")

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(OSError, match="No space left"):
        write()
    monkeypatch.undo()
    assert path.read_bytes() == b"the previous file"
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    write()
    assert path.stat().st_size > 1000
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
