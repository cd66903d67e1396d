"""Figures (matplotlib, written as PNG without a display)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from ._io import atomic_write  # noqa: E402
from .data.navigation import box_rectangle  # noqa: E402

__all__ = ["add_box", "label_axes", "plot_dataset_figure", "plot_generated", "save_figure"]

_ADVERB_COLOURS = {"slow": "tab:blue", None: "tab:green", "fast": "tab:red"}
_SIZE_COLOURS = {1.0: "tab:green", 2.0: "tab:orange", 3.0: "tab:purple"}


def add_box(ax, box_size: float, **kwargs):
    """Draw the scenario's box of a given size on ``ax``."""
    cx, cy, side = box_rectangle(box_size)
    style = {"facecolor": "0.85", "edgecolor": "0.3", "zorder": 0} | kwargs
    ax.add_patch(Rectangle((cx - side / 2, cy - side / 2), side, side, **style))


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


def plot_generated(result, env_names, env, path):
    """A generated motion: the path (with the box when the scenario has one) and speed."""
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
    traj = result.trajectory
    if "box_size" in env_names and "box_size" in env:
        add_box(ax, env["box_size"])
    ax.plot(traj["x"], traj["y"], color="tab:blue", lw=2)
    ax.plot(traj["x"].iloc[0], traj["y"].iloc[0], "ko", ms=4)
    ax2.plot(traj["t"], traj["speed"], color="tab:blue")
    label_axes(ax, ax2, f"{result.primitive} (p = {result.probability:.2f})",
               f"duration {result.duration:.2f} s")
    fig.tight_layout()
    save_figure(fig, path)
