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
from .data.navigation import box_rectangle  # noqa: E402

__all__ = ["FORMATS", "add_box", "figure_format", "label_axes", "plot_dataset_figure",
           "plot_generated", "save_figure"]

FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}

_ADVERB_COLOURS = {"slow": "tab:blue", None: "tab:green", "fast": "tab:red"}
_SIZE_COLOURS = {1.0: "tab:green", 2.0: "tab:orange", 3.0: "tab:purple"}


def add_box(ax, box_size: float, **kwargs):
    """Draw the scenario's box of a given size on ``ax``."""
    cx, cy, side = box_rectangle(box_size)
    style = {"facecolor": "0.85", "edgecolor": "0.3", "zorder": 0} | kwargs
    ax.add_patch(Rectangle((cx - side / 2, cy - side / 2), side, side, **style))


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


def _adverb(demo):
    extra = demo.sentence[len(demo.primitive):].split()
    return extra[0] if extra else None


def plot_dataset_figure(dataset, path, detour="go behind the box right", turn="turn left"):
    """The paper's Fig. 5: a detour primitive by box size (top), a turn by speed (bottom).

    Top: paths of ``detour`` without adverb, coloured by box size, with the boxes. Bottom
    left: paths of ``turn`` coloured by adverb (box size 2); bottom right: their speed over
    time, where the durations differ.
    """
    fig = plt.figure(figsize=(10, 8))
    ax_top = fig.add_subplot(2, 1, 1)
    for size in sorted({d.env["box_size"] for d in dataset.by_primitive(detour)}):
        demos = [d for d in dataset.by_primitive(detour)
                 if d.env["box_size"] == size and _adverb(d) is None]
        add_box(ax_top, size, facecolor="none",
                edgecolor=_SIZE_COLOURS.get(size, "0.3"), linestyle="--")
        for i, d in enumerate(demos):
            ax_top.plot(d.xy[:, 0], d.xy[:, 1], color=_SIZE_COLOURS.get(size, "k"), lw=1,
                        label=f"box size {size:g}" if i == 0 else None)
    label_axes(ax_top, path_title=f"'{detour}' for box sizes 1, 2 and 3")
    ax_top.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=8)

    ax_path = fig.add_subplot(2, 2, 3)
    ax_speed = fig.add_subplot(2, 2, 4)
    seen = set()
    for d in dataset.by_primitive(turn):
        adv = _adverb(d)
        if d.env.get("box_size", 2.0) != 2.0:
            continue
        label = (adv or "normal") if adv not in seen else None
        seen.add(adv)
        colour = _ADVERB_COLOURS.get(adv, "k")
        ax_path.plot(d.xy[:, 0], d.xy[:, 1], color=colour, lw=1, label=label)
        speed = (((d.xy[1:] - d.xy[:-1]) ** 2).sum(axis=1) ** 0.5) / (d.t[1:] - d.t[:-1])
        ax_speed.plot(d.t[1:], speed, color=colour, lw=0.8, label=label)
    label_axes(ax_path, ax_speed, f"'{turn}': slow, normal, fast", "speed over time")
    ax_path.legend(fontsize=8)
    ax_speed.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def plot_generated(result, env_names, env, path, demos=(), obstacles=None):
    """A generated motion: the path (equal aspect, with the scene's obstacles) and speed.

    ``demos``: paths (n, 2) of training demonstrations (e.g.
    :meth:`~phmm_pyro.MotionLanguageSystem.nearest_demos`), drawn faintly behind the
    generated path so one sees at a glance whether the motion is plausible.
    ``obstacles``: rectangles ``(x_min, y_min, x_max, y_max)``; default: the navigation
    scenario's box when ``box_size`` is a feature.
    """
    figure_format(path)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.8))
    traj = result.trajectory
    if obstacles is None and "box_size" in env_names and "box_size" in env:
        if env["box_size"] > 0:
            add_box(ax, env["box_size"])
    for x0, y0, x1, y1 in obstacles or ():
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="0.85",
                               edgecolor="0.3", zorder=0))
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
