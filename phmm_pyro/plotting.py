"""Figures (matplotlib, written as PNG without a display)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ._io import atomic_write  # noqa: E402

__all__ = ["label_axes", "plot_generated", "plot_paths", "plt", "save_figure"]


def label_axes(path_ax=None, speed_ax=None, path_title=None, speed_title=None):
    """The library's axis conventions: a path in metres (equal aspect) and speed over time."""
    if path_ax is not None:
        path_ax.set_aspect("equal")
        path_ax.set_xlabel("x [m]")
        path_ax.set_ylabel("y [m]")
        if path_title:
            path_ax.set_title(path_title)
    if speed_ax is not None:
        speed_ax.set_xlabel("t [s]")
        speed_ax.set_ylabel("speed [m/s]")
        if speed_title:
            speed_ax.set_title(speed_title)


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> None:
    """Save ``fig`` as PNG atomically and close it."""
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)


def plot_generated(result, path, scenario=None, env=None):
    """A generated motion: the path (x, y; 3-D motions projected) and the speed over time.

    ``scenario.draw_environment(ax, env)`` draws the scene when a scenario is given.
    """
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
    traj = result.trajectory
    if scenario is not None and env:
        scenario.draw_environment(ax, env)
    ax.plot(traj["x"], traj["y"], color="tab:blue", lw=2)
    ax.plot(traj["x"].iloc[0], traj["y"].iloc[0], "ko", ms=4)
    ax2.plot(traj["t"], traj["speed"], color="tab:blue")
    label_axes(ax, ax2, f"{result.primitive} (p = {result.probability:.2f})",
               f"duration {result.duration:.2f} s")
    fig.tight_layout()
    save_figure(fig, path)


def plot_paths(dataset, path):
    """Every demonstration's path (x, y; 3-D paths projected), one colour per primitive."""
    import numpy as np

    fig, ax = plt.subplots(figsize=(7, 6))
    colours = plt.cm.tab20(np.linspace(0, 1, max(len(dataset.primitives), 2)))
    for prim, c in zip(dataset.primitives, colours, strict=False):
        for i, d in enumerate(dataset.by_primitive(prim)):
            ax.plot(d.xy[:, 0], d.xy[:, 1], color=c, lw=0.8, label=prim if i == 0 else None)
    label_axes(ax, path_title=f"{len(dataset)} demonstrations")
    ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
