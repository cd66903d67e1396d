"""Figures (matplotlib, without a display), written in the format their extension names."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from ._io import atomic_write  # noqa: E402

__all__ = ["FORMATS", "draw_obstacles", "figure_format", "label_axes", "plot_generated",
           "plot_paths", "plt", "save_figure"]

FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}


def draw_obstacles(ax, obstacles, **kwargs):
    """Draw rectangles ``(x_min, y_min, x_max, y_max)`` on ``ax``."""
    style = {"facecolor": "0.85", "edgecolor": "0.3", "zorder": 0} | kwargs
    for x0, y0, x1, y1 in obstacles:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, **style))


def label_axes(path_ax=None, speed_ax=None, path_title=None, speed_title=None):
    """The library's axis conventions: a path in metres (equal aspect) and speed over time."""
    for ax in (path_ax, speed_ax):
        if ax is not None:  # few, unclipped ticks: labels never run into each other
            ax.xaxis.set_major_locator(MaxNLocator(nbins=5))
            ax.yaxis.set_major_locator(MaxNLocator(nbins=6))
    if path_ax is not None:
        path_ax.set_aspect("equal", adjustable="datalim")
        path_ax.set_xlabel("x [m]")
        path_ax.set_ylabel("y [m]")
        if path_title:
            path_ax.set_title(path_title)
    if speed_ax is not None:
        speed_ax.set_xlabel("t [s]")
        speed_ax.set_ylabel("speed [m/s]")
        if speed_title:
            speed_ax.set_title(speed_title)


def figure_format(path: str | os.PathLike) -> str:
    """The file format a figure path names by its extension (``.png``, ``.pdf``, ``.svg``);
    ``ValueError`` for any other, before anything is drawn."""
    ext = Path(path).suffix.lower()
    if ext not in FORMATS:
        raise ValueError(f"plot {str(path)!r}: unsupported figure format {ext or '(none)'!r}; "
                         f"use one of {sorted(FORMATS)}")
    return FORMATS[ext]


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> None:
    """Save ``fig`` atomically in the format its extension names, and close it."""
    fmt = figure_format(path)
    try:
        with atomic_write(path, "wb") as fh:
            fig.savefig(fh, format=fmt, dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)


def plot_generated(result, path, scenario=None, env=None, demos=(), obstacles=None):
    """A generated motion: the path (x, y, equal aspect; 3-D motions projected) and the
    speed over time, in the format ``path``'s extension names.

    ``scenario.draw_environment(ax, env)`` draws the scene when a scenario is given;
    ``obstacles``: rectangles ``(x_min, y_min, x_max, y_max)`` drawn otherwise.
    ``demos``: paths (n, 2+) of training demonstrations (e.g.
    :meth:`~phmm_pyro.MotionLanguageSystem.nearest_demos`), drawn faintly behind the
    generated path so one sees at a glance whether the motion is plausible.
    """
    figure_format(path)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.8))
    traj = result.trajectory
    if scenario is not None and env:
        scenario.draw_environment(ax, env)
    elif obstacles:
        draw_obstacles(ax, obstacles)
    for i, xy in enumerate(demos):
        ax.plot(xy[:, 0], xy[:, 1], color="0.55", lw=1, alpha=0.45, zorder=1,
                label=f"nearest training demos ({len(demos)})" if i == 0 else None)
    ax.plot(traj["x"], traj["y"], color="tab:blue", lw=2, zorder=2, label="generated")
    ax.plot(traj["x"].iloc[0], traj["y"].iloc[0], "ko", ms=4, zorder=3)
    ax2.plot(traj["t"], traj["speed"], color="tab:blue")
    ax2.set_ylim(bottom=0)
    flag = "  [ambiguous]" if getattr(result, "ambiguous", False) else ""
    label_axes(ax, ax2, f"{result.primitive} (p = {result.probability:.2f}){flag}",
               f"duration {result.duration:.2f} s")
    if len(demos):
        ax.legend(fontsize=8, loc="best")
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
