"""The frames of a task, drawn: world, arm bases, start TCPs, objects, grasp points and targets.

A task file gives everything in one world frame (``docs/frames.md``): the
objects and their grasp points, the targets, and where each arm's base
stands (``[[rig.arms]]`` or the layout's default).  Demonstrations are in
that frame too, or in each arm's base frame (``[demonstrations] frame =
"base"``).  :func:`frames_figure` draws a task's frames from above (x-y)
and from the side (x-z), so a user can check their cell against the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dereps.atomic import atomic_savefig
from dereps.rotations import quat_to_matrix, rotate

__all__ = ["frames_figure"]

#: Length of a drawn frame axis, m.
AXIS_LENGTH = 0.12
_AXIS_COLOURS = ("tab:red", "tab:green", "tab:blue")


def _frame(ax: Any, pos: np.ndarray, R: np.ndarray, dims: tuple[int, int], label: str,
           length: float = AXIS_LENGTH) -> None:
    """Draw the projection of a frame (axes x, y, z in red, green, blue) on plane ``dims``."""
    i, j = dims
    for a in range(3):
        d = R[:, a] * length
        if np.hypot(d[i], d[j]) < 1e-3 * length:
            ax.plot(pos[i], pos[j], marker="o" if d[3 - i - j] > 0 else "x",
                    color=_AXIS_COLOURS[a], ms=5, mfc="none")  # along the view axis
            continue
        ax.annotate("", xy=(pos[i] + d[i], pos[j] + d[j]), xytext=(pos[i], pos[j]),
                    arrowprops={"arrowstyle": "->", "color": _AXIS_COLOURS[a], "lw": 1.5})
        ax.plot(pos[i] + d[i], pos[j] + d[j], alpha=0.0)  # the tip inside the axes' limits
    ax.text(pos[i], pos[j], f" {label}", fontsize=8, va="top")


def _boxes(ax: Any, obj: Any, dims: tuple[int, int]) -> None:
    """Outline each box of ``obj`` (its convex hull projected on plane ``dims``)."""
    from itertools import product

    i, j = dims
    for centre, half in obj.boxes:
        corners = np.array(list(product((-1, 1), repeat=3))) * np.asarray(half)
        world = np.asarray(obj.pos) + rotate(np.asarray(obj.quat), corners + np.asarray(centre))
        pts = world[:, [i, j]]
        c = pts.mean(axis=0)
        order = np.argsort(np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0]))
        hull = pts[order]
        ax.fill(hull[:, 0], hull[:, 1], color=obj.rgba[:3] if len(obj.rgba) else "grey",
                alpha=0.35, lw=0.8, ec="k")


def frames_figure(task: Any, path: str | Path) -> Path:
    """Draw ``task``'s frames from above and from the side into ``path`` (PNG).

    Parameters
    ----------
    task : TaskSpec
        A loaded task (:func:`dereps.tasks.spec.load_task`).
    path : str or Path
        Output image.

    Returns
    -------
    Path
        ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dereps.demos.frames import key_points

    rig = task.rig.build()
    base_pos, base_quat = rig.arm_base_world()
    tcp_pos, tcp_quat = rig.initial_tcp()
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, dims, title in ((axes[0], (0, 1), "from above (x-y)"),
                            (axes[1], (0, 2), "from the side (x-z)")):
        _frame(ax, np.zeros(3), np.eye(3), dims, "world", length=1.5 * AXIS_LENGTH)
        for a, name in enumerate(rig.arm_names):
            _frame(ax, base_pos[a], quat_to_matrix(base_quat[a]), dims, f"{name} base")
            _frame(ax, tcp_pos[a], quat_to_matrix(tcp_quat[a]), dims, f"{name} TCP",
                   length=0.6 * AXIS_LENGTH)
        for obj in task.scene.objects:
            _boxes(ax, obj, dims)
        labels: list[tuple[np.ndarray, list[str]]] = []
        for what, arm, t, pos in key_points(task):
            marker = "+" if what.startswith("target") else "o"
            ax.plot(pos[dims[0]], pos[dims[1]], marker, color="k", ms=7, mfc="none")
            text = f"arm {arm} {what.split()[-1]} t={t:g}s"
            near = [lab for p, lab in labels if np.linalg.norm(p - pos[list(dims)]) < 0.01]
            if near:
                if text not in near[0]:
                    near[0].append(text)
            else:
                labels.append((pos[list(dims)], [text]))
        for p, lab in labels:
            ax.text(p[0], p[1], "  " + ", ".join(lab), fontsize=6, va="bottom", color="0.3")
        ax.set_aspect("equal")
        ax.set_xlabel(f"{'xyz'[dims[0]]} (m)")
        ax.set_ylabel(f"{'xyz'[dims[1]]} (m)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.margins(0.1)
    fig.suptitle(f"task {task.name!r}: frames (x red, y green, z blue; o / x: toward / away "
                 "from the viewer), grasp points o, targets +", fontsize=9)
    fig.tight_layout()
    out = Path(path)
    atomic_savefig(fig, out, dpi=120)
    plt.close(fig)
    return out
