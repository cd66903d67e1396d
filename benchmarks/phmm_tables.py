"""The README's transfer tables from ``phmm_experiment.py`` outputs (the raw per-seed CSVs).

    python benchmarks/phmm_tables.py phmm_default.csv [phmm_perturbed.csv ...]

Prints two Markdown tables, one row per (scenario, configuration): the transfer table
(seen, held out, orderings, extent slope, the new primitive) and the per-primitive table
(the worst primitive's mean error in range, mean +- std over seeds; the worst single query in
range on any seed; the extrapolated box sizes). Where the runs carry ``reference`` (the
encoder's reference direction) a third table compares the references and the ``siblings``
protocol: seen and held-out errors, the held-out primitive's lateral extent error over box
0.8-5 (% of the truth's), its slope over the truth's, per protocol. A fourth table has one
row per (scenario, reference, features, protocol, configuration): the held-out errors, the
worst single query over the seeds and which it was (sentence @ box, seed), the seeds with
durations ordered and with the extent increasing, and for ``new_primitive`` the sentence
recognition (lowest posterior of the right primitive over its sentences with each adverb,
latent / naive language model, and how many sentences named another primitive).
"""

from __future__ import annotations

import sys

import pandas as pd

CONFIG = ["parametrisation", "theta_words", "dependency", "sharing", "speed", "path"]


def label(row) -> str:
    if row["dependency"] in ("nearest demonstration", "direct GMR"):
        return row["dependency"]
    if row["dependency"] == "none":
        return "tHMM (`none`)"
    if str(row["theta_words"]).endswith("no anchor"):
        return "first implementation: state, gmm, shared, no anchor"
    out = f"{row['parametrisation']}, {row['dependency']}, {row['sharing']}"
    if row["theta_words"] not in ("all", "-"):
        out += f", theta {row['theta_words']}"
    if row.get("speed") == "pooled":
        out += ", pooled speed"
    if row.get("path") == "free":
        out += ", free path"
    return out


def pm(x, digits=2) -> str:
    x = pd.to_numeric(pd.Series(x), errors="coerce").dropna()
    if x.empty:
        return "-"
    return f"{x.mean():.{digits}f} ± {x.std(ddof=0):.{digits}f}"


def pair(sub, group) -> str:
    g = sub[sub.group == group]
    if g.empty:
        return "-"
    return f"{pm(g.position_error_pct)} / {pm(g.duration_error_pct)}"


def count(sub, col) -> str:
    g = sub[sub.group == "held_out"]
    if col not in g or g[col].isna().all():
        return "-"
    return str(int(g[col].astype(bool).sum()))


def extent(sub) -> str:
    g = sub[sub.group == "held_out"]
    if "extent_error_pct" not in g or g.extent_error_pct.isna().all():
        return "-"
    return f"{pm(g.extent_error_pct)} ({pm(g.extent_slope_ratio)})"


def reference_table(table) -> list[str]:
    out = ["| scenario | reference | features | system | paper: seen position / duration % "
           "| paper: held out position / duration % | paper: extent error % (slope) | "
           "siblings: held out position / duration % | siblings: extent error % (slope) | "
           "seeds |", "|---|---|---|---|---|---|---|---|---|---|"]
    keys = ["scenario", "reference", "features"] + CONFIG
    for (scen, ref, feat, *cfg), sub in table.groupby(keys, sort=False, dropna=False):
        if ref == "-":
            continue
        paper, sib = sub[sub.protocol == "paper"], sub[sub.protocol == "siblings"]
        out.append(f"| {scen} | {ref} | {feat} | {label(dict(zip(CONFIG, cfg, strict=True)))}"
                   f" | {pair(paper, 'seen')} | {pair(paper, 'held_out')} | {extent(paper)} | "
                   f"{pair(sib, 'held_out')} | {extent(sib)} | {sub.seed.nunique()} |")
    return out


def worst(held, col, query) -> str:
    """The largest ``col`` over the seeds, with its query and seed where recorded."""
    if col not in held or held[col].isna().all():
        return "-"
    row = held.loc[held[col].idxmax()]
    where = f" ({row[query]}, seed {int(row.seed)})" if query in held and \
        isinstance(row[query], str) else ""
    return f"{row[col]:.2f}{where}"


def recognised(held) -> str:
    cols = [f"recognised_{k}_{m}" for k in ("latent", "naive") for m in ("min_p", "wrong")]
    if any(c not in held for c in cols) or held[cols[0]].isna().all():
        return "-"
    return (f"{held[cols[0]].min():.3f} / {held[cols[2]].min():.3f} "
            f"({int(held[cols[1]].sum())} / {int(held[cols[3]].sum())} wrong)")


def protocol_table(table) -> list[str]:
    out = ["| scenario | reference | features | protocol | system | held out: position / "
           "duration % | worst query: position % | worst query: duration % | ordered / "
           "extent increasing (seeds) | recognised: min p latent / naive | seeds |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    keys = ["scenario", "reference", "features", "protocol"] + CONFIG
    for (scen, ref, feat, prot, *cfg), sub in table.groupby(keys, sort=False, dropna=False):
        held = sub[sub.group == "held_out"]
        if held.empty or ref == "-":
            continue
        n = held.seed.nunique()
        order = f"{count(sub, 'durations_ordered')}/{count(sub, 'extent_increasing')} of {n}"
        out.append(f"| {scen} | {ref} | {feat} | {prot} | "
                   f"{label(dict(zip(CONFIG, cfg, strict=True)))} | {pair(sub, 'held_out')} | "
                   f"{worst(held, 'position_error_pct_max', 'worst_position_query')} | "
                   f"{worst(held, 'duration_error_pct_max', 'worst_duration_query')} | "
                   f"{order} | {recognised(held)} | {n} |")
    return out


def main(paths):
    frames = []
    for p in paths:
        t = pd.read_csv(p)
        if "speed" not in t:
            t["speed"] = "dependency"
        if "path" not in t:
            t["path"] = "-"  # runs before the geometric path
        frames.append(t)
    table = pd.concat(frames, ignore_index=True)
    table["speed"] = table["speed"].fillna("-")
    table["path"] = table["path"].fillna("-")
    if "features" in table:  # only heading features have a choice of path
        table.loc[table.features.fillna("heading") != "heading", "path"] = "-"
    rows, per = [], []
    for (scen, *cfg), sub in table.groupby(["scenario"] + CONFIG, sort=False, dropna=False):
        name = label(dict(zip(CONFIG, cfg, strict=True)))
        paper, new = sub[sub.protocol == "paper"], sub[sub.protocol == "new_primitive"]
        n = paper.seed.nunique()
        order = "/".join(count(paper, c) for c in ("durations_ordered", "marginal_ordered",
                                                   "extent_increasing"))
        held = paper[paper.group == "held_out"]
        slope = pm(held.extent_slope_ratio) if "extent_slope_ratio" in held else "-"
        new_inc = count(new, "extent_increasing")
        rows.append(f"| {scen} | {name} | {pair(paper, 'seen')} | {pair(paper, 'held_out')} | "
                    f"{order} | {slope} | {pair(new, 'held_out')} | "
                    f"{new_inc + '/' + str(new.seed.nunique()) if new_inc != '-' else '-'} |")
        w = paper[paper.group == "per_primitive_worst"]
        if not w.empty:
            per.append(f"| {scen} | {name} | {pm(w.position_error_pct)} / "
                       f"{pm(w.duration_error_pct)} | "
                       f"{w.position_error_pct_max.max():.2f} / "
                       f"{w.duration_error_pct_max.max():.2f} | {pair(paper, 'extrapolated')} "
                       f"| {n} |")
    print("| scenario | system | seen: position / duration % | held out: position / duration "
          "% | ordered (of 5) | extent slope / truth | new primitive: position / duration % "
          "| new: extent increasing |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print()
    print("| scenario | system | worst primitive (mean over seeds): position / duration % | "
          "worst single query (any seed): position / duration % | extrapolated (box 0.8, 4, "
          "5): position / duration % | seeds |")
    print("|---|---|---|---|---|---|")
    print("\n".join(per))
    if "reference" in table:
        print()
        print("\n".join(reference_table(table)))
        print()
        print("\n".join(protocol_table(table)))


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(sys.argv[1:])
