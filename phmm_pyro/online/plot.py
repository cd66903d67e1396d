"""The recognition figure: posteriors over time above the path."""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["plot_recognition"]


def plot_recognition(table: pd.DataFrame, xy, path, named: str | None = None,
                     remainder: pd.DataFrame | None = None):
    """Posteriors over time (top) above the path coloured by the best primitive (bottom).

    ``table`` is :func:`recognize_trajectory`'s output, ``xy`` the (T, 2) positions; the
    first time the disagreement flag is raised is marked on both panels. Written as PNG.
    """
    from ..plotting import label_axes, plt, save_figure

    xy = np.asarray(xy, dtype=np.float64)
    names = [c[2:-1] for c in table.columns if c.startswith("p[")]
    colours = {n: plt.cm.tab10(i % 10) for i, n in enumerate(names)}
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 9), height_ratios=(1, 1.4))
    for n in names:
        ax.plot(table.t, table[f"p[{n}]"], color=colours[n], lw=2.5 if n == named else 1.2,
                label=n + (" (named)" if n == named else ""))
    if named is not None and "named_tempered" in table.columns:
        ax.plot(table.t, table.named_tempered, color=colours.get(named, "k"), ls=":", lw=1.5,
                label="named, tempered (rule)")
    flagged = table.t[table.disagreement]
    if len(flagged):
        ax.axvline(flagged.iloc[0], color="k", ls="--", lw=1, label="disagreement")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("posterior")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    for n in names:
        sel = (table.best == n).to_numpy()
        if sel.any():
            ax2.scatter(xy[sel, 0], xy[sel, 1], s=4, color=colours[n])
    if remainder is not None:
        ax2.plot(remainder.x, remainder.y, "k--", lw=1, label="predicted remainder")
        ax2.legend(fontsize=7)
    if len(flagged):
        k = int(np.flatnonzero(table.disagreement.to_numpy())[0])
        ax2.plot(*xy[k], "kx", ms=10, mew=2)
    label_axes(ax2, path_title="path, coloured by the best primitive at each sample")
    fig.tight_layout()
    save_figure(fig, path)
