"""The navigation scenario's figures: the paper's Figs. 5-8 with the numbers they show (PNG +
CSV), and its box drawn on any path plot.

- Fig. 5: the dataset (a detour by box size, a turn by speed);
- Fig. 6: the held-out primitive generated with no adverb, ``slow`` and ``fast``;
- Fig. 7: the held-out primitive for box sizes 0.8, 1, 2, 3, 4, 5;
- Fig. 8: the marginal queries P(f | fast=1, slow=0), (0, 0), (0, 1).

``paper_results.csv`` collects the orderings of docs/design.md section 8 with their numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.patches import Rectangle

from ..data.navigation import box_rectangle, ground_truth
from ..io.files import atomic_write
from ..plotting import label_axes, plt, save_figure

__all__ = ["add_box", "paper_figures", "plot_dataset_figure"]

HELD_OUT = "go behind the box left"
BOXES = (0.8, 1.0, 2.0, 3.0, 4.0, 5.0)


_ADVERB_COLOURS = {"slow": "tab:blue", None: "tab:green", "fast": "tab:red"}
_SIZE_COLOURS = {1.0: "tab:green", 2.0: "tab:orange", 3.0: "tab:purple"}


def add_box(ax, box_size: float, **kwargs):
    """Draw the scenario's box of a given size on ``ax``."""
    cx, cy, side = box_rectangle(box_size)
    style = {"facecolor": "0.85", "edgecolor": "0.3", "zorder": 0} | kwargs
    ax.add_patch(Rectangle((cx - side / 2, cy - side / 2), side, side, **style))


def _adverb(demo):
    """The scenario's sentences are ``primitive [adverb]``."""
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


def _csv(frame, path):
    with atomic_write(path, "w") as fh:
        frame.to_csv(fh, index=False)
    return path


def _extent(xy):
    return float(np.abs(xy[:, 0]).max())


def _panel(motions, labels, title, path, box=None, boxes=None):
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(motions)))
    for m, label, c, i in zip(motions, labels, colours, range(len(motions)), strict=True):
        if boxes is not None:
            add_box(ax, boxes[i], facecolor="none", edgecolor=c, linestyle="--")
        ax.plot(m.trajectory["x"], m.trajectory["y"], color=c, lw=2, label=label)
        ax2.plot(m.trajectory["t"], m.trajectory["speed"], color=c, label=f"{label}: "
                 f"{m.duration:.2f} s")
    if box is not None:
        add_box(ax, box)
    label_axes(ax, ax2, title, "speed and execution time")
    ax.legend(fontsize=8)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    return path


def paper_figures(system, out_dir, holdout=(HELD_OUT,), dataset=None) -> list[Path]:
    """Write the four figures, their CSVs and ``paper_results.csv`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lib = system.library
    prim = next(iter(holdout)) if holdout else HELD_OUT
    written = []
    if dataset is not None:
        written.append(out / "fig5_dataset.png")
        plot_dataset_figure(dataset, written[-1])
        rows = [{"demo_id": d.demo_id, "primitive": d.primitive, "sentence": d.sentence,
                 "box_size": d.env.get("box_size"), "duration_s": d.duration,
                 "lateral_extent_m": _extent(d.xy)}
                for d in dataset if d.primitive in ("go behind the box right", "turn left")]
        written.append(_csv(pd.DataFrame(rows), out / "fig5_dataset.csv"))
    # Fig. 6: adverbs at box size 2.
    adverbs = [(None, "none"), ("slow", "slow"), ("fast", "fast")]
    m6 = [lib.generate(prim, lib.theta(prim if a is None else f"{prim} {a}",
                                       {"box_size": 2.0})[0]) for a, _ in adverbs]
    written.append(_panel(m6, [lab for _, lab in adverbs], f"'{prim}': none / slow / fast",
                          out / "fig6_adverbs.png", box=2.0))
    f6 = pd.DataFrame({"adverb": [lab for _, lab in adverbs],
                       "duration_s": [m.duration for m in m6],
                       "true_duration_s": [ground_truth(prim, a, 2.0)[0][-1] for a, _ in adverbs],
                       "lateral_extent_m": [_extent(m.xy) for m in m6]})
    written.append(_csv(f6, out / "fig6_adverbs.csv"))
    # Fig. 7: box sizes.
    m7 = [lib.generate(prim, lib.theta(prim, {"box_size": b})[0]) for b in BOXES]
    written.append(_panel(m7, [f"box {b:g}" for b in BOXES], f"'{prim}' by box size",
                          out / "fig7_box_sizes.png", boxes=BOXES))
    f7 = pd.DataFrame({"box_size": BOXES, "lateral_extent_m": [_extent(m.xy) for m in m7],
                       "true_lateral_extent_m": [_extent(ground_truth(prim, None, b)[1])
                                                 for b in BOXES],
                       "duration_s": [m.duration for m in m7],
                       "extrapolated": [bool(m.extrapolated) for m in m7]})
    written.append(_csv(f7, out / "fig7_box_sizes.csv"))
    # Fig. 8: marginal queries on the adverb words only.
    fast, slow = lib.index_of("word:fast"), lib.index_of("word:slow")
    theta, _ = lib.theta(prim, {"box_size": 2.0})
    queries = [("fast=1, slow=0", 1, 0), ("fast=0, slow=0", 0, 0), ("fast=0, slow=1", 0, 1)]
    m8 = []
    for _, vf, vs in queries:
        q = theta.copy()
        q[fast], q[slow] = vf, vs
        m8.append(lib.generate(prim, q, given=[fast, slow]))
    written.append(_panel(m8, [q[0] for q in queries], f"'{prim}': marginal adverb queries",
                          out / "fig8_marginal.png", box=2.0))
    f8 = pd.DataFrame({"query": [q[0] for q in queries],
                       "duration_s": [m.duration for m in m8],
                       "lateral_extent_m": [_extent(m.xy) for m in m8]})
    written.append(_csv(f8, out / "fig8_marginal.csv"))
    d6, e7, d8 = f6.set_index("adverb").duration_s, f7.lateral_extent_m.to_numpy(), \
        f8.duration_s.to_numpy()
    results = pd.DataFrame([
        {"check": "Fig. 6 durations fast < none < slow",
         "holds": bool(d6["fast"] < d6["none"] < d6["slow"]),
         "numbers": f"fast {d6['fast']:.2f} s, none {d6['none']:.2f} s, slow {d6['slow']:.2f} s"},
        {"check": "Fig. 7 lateral extent increases over box sizes 0.8..5",
         "holds": bool(np.all(np.diff(e7) > 0)),
         "numbers": ", ".join(f"{b:g}: {e:.3f} m" for b, e in zip(BOXES, e7, strict=True))},
        {"check": "Fig. 8 marginal durations fast < none < slow",
         "holds": bool(d8[0] < d8[1] < d8[2]),
         "numbers": ", ".join(f"{q[0]}: {d:.2f} s" for q, d in zip(queries, d8, strict=True))},
    ])
    written.append(_csv(results, out / "paper_results.csv"))
    return written
