"""Transfer of the generalized parameter model: parametrisation x dependency x sharing.

    python benchmarks/phmm_experiment.py out=phmm.csv [seeds=[0,1,2,3,4]]
        [scenario=default|perturbed] [parametrisations=[state,relative,effects]]
        [dependencies=[none,linear,gmm,gmm_groups,gmm_groups_em]]
        [sharings=[shared,per_primitive]] [theta_words=[all,modifiers,interactions]]
        [theta_words_for=[effects]] [protocols=[paper,new_primitive]] [baselines=true]
        [regeneration=true] [first_implementation=true] [features=heading]
        [time_axis=phase] [n_states=8] [speeds=[dependency,pooled]] [signed_floor=0.03]
        [reference=demo|task] [features=heading|position|...] [path=auto|free]

Without options: one seed, every parametrisation x dependency x sharing, the theta words of
the shared ``effects`` models, and the first implementation's row (state, gmm, no anchor).
The README's tables: ``seeds=[0,1,2,3,4] parametrisations=[effects] theta_words=[all]
baselines=true regeneration=true``, on ``scenario=default`` and ``scenario=perturbed``.

Protocols (DESIGN.md sections 6 and 8):

- ``paper``: every primitive trained on all its demos; the shared dependency model is fitted
  without ``go behind the box left`` (its own tHMM is still trained).
- ``new_primitive``: ``go behind the box left`` is taught from its three plain demos only
  (no adverb, box 2); the other primitives are complete; the shared model never sees it.
- ``siblings``: as ``paper``, with the held-out primitive's closest sibling
  (``go behind the box right``) held out of the shared fit too; ``held_out`` is both
  primitives, so the words and the box reach them only through the other five.

``path=free`` (an ablation): the ``effects`` layout's first coordinate is the log duration
ratio itself, not what the path length implied by the lateral-slope gain leaves of it
(``auto``, the library's default: geometric with heading features).

``reference=task`` measures headings from the training demos' mean start heading (the
encoder's ``reference`` option) instead of each demo's first 3 cm.

``scenario=perturbed`` uses a navigation scenario with other geometry, rate (30 Hz), speed,
adverb factors, jitter and noise (``PERTURBED``), to check that nothing is tuned to the
default one. Every configuration is compared with the scenario's noise-free ground truth:

- ``seen``: the other six primitives, every adverb, box sizes 1, 2, 3;
- ``held_out``: ``go behind the box left``, every adverb, box 1, 2, 3 (``new_primitive``:
  box 1, 2, 3, 5);
- ``extrapolated``: every primitive at box sizes 0.8, 4, 5.

Writes one row per (protocol, seed, parametrisation, theta_words, dependency, sharing, group)
with mean and max position error (% of path length), end-point error (m) and duration error
(%), plus, for the held-out primitive: the duration ordering fast < none < slow, the same
for the marginal queries on (fast, slow), the lateral extent over box 0.8, 1, 2, 3, 4, 5
(increasing?, least-squares slope over the truth's), and the worst single query per
primitive, with the query it was (``worst_position_query``, ``worst_duration_query``:
sentence @ box). For ``new_primitive`` the held-out rows also carry the sentence ->
primitive recognition of every sentence of the held-out primitive with each adverb (after
and before its name), by the latent and the naive language models fitted on the protocol's
data: the lowest posterior of the right primitive and the number of sentences naming
another (``recognised_{latent,naive}_{min_p,wrong}``). A second file ``*_summary.csv`` has mean +- std over seeds, and with
``regeneration=true`` ``*_regeneration.csv`` has the bound of regenerating every demo from
its own adapted parameters.
"""

from __future__ import annotations

import functools
import itertools
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

from phmm_pyro.data import ADVERBS, make_navigation_dataset
from phmm_pyro.data.navigation import ScenarioConfig, ground_truth
from phmm_pyro.evaluation import trajectory_errors
from phmm_pyro.invariants import InvariantEncoder, PositionEncoder
from phmm_pyro.language import Vocabulary
from phmm_pyro.library import few_demo_dataset, fit_library
from phmm_pyro.models import ConvergenceWarning, TimeBasedHMM, fit_thmms
from phmm_pyro.parametrisation.dependency import GMMDependency, LinearDependency, NoDependency

HELD_OUT = "go behind the box left"
SIBLING = "go behind the box right"
METRICS = ["position_error_pct", "endpoint_error_m", "duration_error_pct"]
EXTENT_BOXES = (0.8, 1.0, 2.0, 3.0, 4.0, 5.0)
# Another navigation scenario with the same semantics: other geometry, rate, speed, adverb
# factors, variation and noise. Used to check figures, never to choose settings.
PERTURBED = ScenarioConfig(rate=30.0, normal_speed=0.4, adverb_factor=(("fast", 0.65),
                                                                        ("slow", 1.5)),
                           box_unit=0.25, box_y=1.0, clearance=0.8, straight_length=2.0,
                           turn_radius=0.6, turn_lead=0.3, beside_length=0.4,
                           duration_jitter=0.1, warp=0.2, lateral_dev=0.02, noise=0.001)
# Dependency models by name: the paper's GMM (k-means++ components), and the GMM with one
# component per training primitive (``init=groups``), kept as fitted or refined by EM.
DEPENDENCIES = {"none": NoDependency, "linear": LinearDependency, "gmm": GMMDependency,
                "gmm_groups": functools.partial(GMMDependency, init="groups", max_iter=0),
                "gmm_groups_em": functools.partial(GMMDependency, init="groups", max_iter=200)}
SCENARIOS = {"default": ScenarioConfig(), "perturbed": PERTURBED}
DEFAULTS = {"out": "phmm.csv", "seeds": [0], "scenario": "default", "features": "heading",
            "time_axis": "phase", "n_states": 8,
            "parametrisations": ["state", "relative", "effects"],
            "dependencies": ["none", "linear", "gmm", "gmm_groups"],
            "sharings": ["shared", "per_primitive"],
            "theta_words": ["all", "modifiers", "interactions"],
            "theta_words_for": ["effects"], "baselines": False, "first_implementation": True,
            "protocols": ["paper", "new_primitive"], "regeneration": False,
            "speeds": ["dependency"], "signed_floor": None, "reference": "demo",
            "path": "auto"}


def sentence(primitive, adverb):
    return primitive if adverb is None else f"{primitive} {adverb}"


def new_primitive_dataset(data, primitive=HELD_OUT, n_demos=3, box=2.0):
    """``primitive`` taught from its first ``n_demos`` plain demos at ``box``; others kept."""
    return few_demo_dataset(data, primitive, n_demos, env={"box_size": box})


def library_generator(lib):
    def generate(p, a, boxes):
        thetas = np.stack([lib.theta(sentence(p, a), {"box_size": b})[0] for b in boxes])
        return [(m.xy, m.duration) for m in lib.generate_many(p, thetas)]
    return generate


def baseline_generator(baseline):
    def generate(p, a, boxes):
        out = []
        for b in boxes:
            _, xy, duration = baseline.generate(p, baseline.theta(sentence(p, a),
                                                                  {"box_size": b}))
            out.append((xy, duration))
        return out
    return generate


def evaluate(generate, cfg, primitives, boxes):
    """Metrics of every (primitive, adverb, box) against the scenario's ground truth;
    ``generate(primitive, adverb, boxes) -> [(xy, duration)]``."""
    if not callable(generate):
        generate = library_generator(generate)
    rows = []
    for p in primitives:
        for a in ADVERBS:
            for b, (xy, duration) in zip(boxes, generate(p, a, boxes), strict=True):
                t, true_xy = ground_truth(p, a, b, cfg=cfg)
                rows.append({"primitive": p, "adverb": a or "none", "box_size": b,
                             "duration_s": duration,
                             **trajectory_errors(xy, duration, true_xy, t[-1])})
    return pd.DataFrame(rows)


def orderings(lib, cfg, primitive=HELD_OUT, extent_boxes=EXTENT_BOXES):
    out = {}
    d = {str(a): lib.generate(primitive, lib.theta(sentence(primitive, a),
                                                   {"box_size": 2.0})[0]).duration
         for a in ADVERBS}
    out["dur_fast"], out["dur_none"], out["dur_slow"] = d["fast"], d["None"], d["slow"]
    out["durations_ordered"] = bool(d["fast"] < d["None"] < d["slow"])
    theta, _ = lib.theta(primitive, {"box_size": 2.0})
    fast, slow = lib.index_of("word:fast"), lib.index_of("word:slow")
    marg = []
    for vf, vs in ((1, 0), (0, 0), (0, 1)):
        q = theta.copy()
        q[fast], q[slow] = vf, vs
        marg.append(lib.generate(primitive, q, given=[fast, slow]).duration)
    out["marginal_ordered"] = bool(marg[0] < marg[1] < marg[2])
    thetas = np.stack([lib.theta(primitive, {"box_size": b})[0] for b in extent_boxes])
    ext = np.array([np.abs(m.xy[:, 0]).max() for m in lib.generate_many(primitive, thetas)])
    true = np.array([np.abs(ground_truth(primitive, None, b, cfg=cfg)[1][:, 0]).max()
                     for b in extent_boxes])
    out["extent_increasing"] = bool(np.all(np.diff(ext) > 0))
    out["extent_slope_ratio"] = float(np.polyfit(extent_boxes, ext, 1)[0] /
                                      np.polyfit(extent_boxes, true, 1)[0])
    out["extent_error_pct"] = float(100 * np.mean(np.abs(ext - true) / true))
    out["extent_m"] = " ".join(f"{e:.3f}" for e in ext)
    out["true_extent_m"] = " ".join(f"{e:.3f}" for e in true)
    return out


def regeneration_bound(lib, data, cfg):
    """Regenerate every demo from its own model lambda_d (``adapted_parameters``: the
    layout's decode of the demo's f, a bound on any dependency model), beside the demo's own
    distance to its ground truth."""
    rows = []
    for name, phmm in lib.phmms.items():
        demos = list(data.by_primitive(name))
        adapted = phmm.adapted_parameters()
        for i, d in enumerate(demos):
            p = adapted.index(i)
            t, mean, _ = phmm.thmm.generate(params=p)
            xy = lib.encoder.decode(t, mean[:, 0], mean[:, 1], lib.starts[name])
            adverb = next((a for a in ADVERBS[1:] if d.sentence.endswith(" " + a)), None)
            tt, true_xy = ground_truth(name, adverb, d.env["box_size"], cfg=cfg)
            own = trajectory_errors(xy, t[-1], d.xy, d.duration)
            floor = trajectory_errors(d.xy, d.duration, true_xy, tt[-1])
            rows.append({"primitive": name, "demo": d.demo_id,
                         "regen_vs_demo_pos_pct": own["position_error_pct"],
                         "regen_vs_demo_dur_pct": own["duration_error_pct"],
                         "demo_vs_truth_pos_pct": floor["position_error_pct"]})
    return pd.DataFrame(rows)


def query_name(row) -> str:
    """One query of ``evaluate``'s table: sentence @ box (e.g. ``turn left fast @ 5``)."""
    adverb = None if row["adverb"] == "none" else row["adverb"]
    return f"{sentence(row['primitive'], adverb)} @ {row['box_size']:g}"


def summarise(sub):
    row = {"n": len(sub)}
    for k in METRICS:
        row[k] = float(sub[k].mean())
    for k, short in (("position_error_pct", "position"), ("duration_error_pct", "duration")):
        worst = sub.loc[sub[k].idxmax()]
        row[f"{k}_max"] = float(worst[k])
        row[f"worst_{short}_query"] = query_name(worst)
    return row


def recognition(data, primitives):
    """Sentence -> primitive for every sentence of ``primitives`` with each adverb (after
    and before the name), by the latent and the naive language model fitted on ``data``'s pairs: the
    lowest posterior of the right primitive and how many sentences name another one."""
    from phmm_pyro.language import make_language_model

    symbols, sentences = [d.primitive for d in data], [d.sentence for d in data]
    out = {}
    for kind in ("latent", "naive"):
        lm = make_language_model(kind).fit(symbols, sentences)
        probs, wrong = [], 0
        for p in primitives:
            for s in {sentence(p, a) for a in ADVERBS} | {f"{a} {p}" for a in ADVERBS[1:]}:
                r = lm.recognize(s)
                wrong += r.best != p
                probs.append(dict(zip(r.symbols, r.probabilities, strict=True)).get(p, 0.0))
        out[f"recognised_{kind}_min_p"] = float(min(probs))
        out[f"recognised_{kind}_wrong"] = int(wrong)
    return out


def configurations(cfg):
    for par, words, dep, sharing, speed in itertools.product(
            cfg.parametrisations, cfg.theta_words, cfg.dependencies, cfg.sharings, cfg.speeds):
        if dep == "none":
            if (par, words, sharing, speed) != (cfg.parametrisations[0], cfg.theta_words[0],
                                                cfg.sharings[0], cfg.speeds[0]):
                continue  # the plain tHMM does not depend on f's parametrisation, theta, ...
            speed = "dependency"
        elif speed != "dependency" and par != "effects":
            continue  # the pooled speed replaces an effects coordinate of a dependency
        if words != cfg.theta_words[0] and (sharing != "shared" or par not in
                                            cfg.theta_words_for):
            continue  # theta's words matter to a shared model; ablated on chosen ones
        yield par, words, dep, sharing, True, speed
    if cfg.first_implementation:
        # The first implementation: state-indexed f, all words, paper GMM, no anchor.
        yield "state", "all", "gmm", "shared", False, "dependency"


def run_protocol(protocol, seed, cfg, scen):
    data = make_navigation_dataset(seed=seed, cfg=scen)
    if protocol == "new_primitive":
        data = new_primitive_dataset(data)
    held_boxes = (1.0, 2.0, 3.0, 5.0) if protocol == "new_primitive" else (1.0, 2.0, 3.0)
    held_out = [HELD_OUT, SIBLING] if protocol == "siblings" else [HELD_OUT]
    encoder = (PositionEncoder() if cfg.features == "position" else InvariantEncoder(
        features=cfg.features, reference=cfg.reference).fit_reference(
        [(d.t, d.xy) for d in data]))
    vocab = Vocabulary.from_sentences(data.sentences)
    seqs = {n: [np.column_stack([d.t, encoder.encode(d.t, d.xy).values])
                for d in data.by_primitive(n)] for n in data.primitives}
    template = TimeBasedHMM(n_states=int(cfg.n_states), time_axis=cfg.time_axis)
    start = time.perf_counter()
    thmms = fit_thmms(seqs, template=template)
    thmm_s = time.perf_counter() - start
    rows = []
    recognised = recognition(data, held_out) if protocol == "new_primitive" else {}
    for par, words, dep, sharing, anchor, speed in configurations(cfg):
        if protocol == "new_primitive" and sharing == "per_primitive" and dep != "none":
            continue  # three plain demos: a per-primitive dependency has nothing to learn
        start = time.perf_counter()
        lib = fit_library(data, features=encoder, dependency=DEPENDENCIES[dep], sharing=sharing,
                          holdout=held_out if sharing == "shared" else [],
                          vocabulary=vocab, thmms=thmms,
                          phmm_kwargs={"parametrisation": par, "theta_words": words,
                                       "anchor": anchor, "speed": speed,
                                       "path": cfg.path if par == "effects" else "auto",
                                       "signed_floor": None if cfg.signed_floor is None
                                       else float(cfg.signed_floor)})
        fit_s = time.perf_counter() - start + thmm_s
        others = [p for p in lib.primitives if p not in held_out]
        seen = evaluate(lib, scen, others, (1.0, 2.0, 3.0))
        held = evaluate(lib, scen, held_out, held_boxes)
        extra = evaluate(lib, scen, lib.primitives, (0.8, 4.0, 5.0))
        base = {"protocol": protocol, "scenario": cfg.scenario, "seed": seed,
                "parametrisation": par if dep != "none" else "-",
                "theta_words": (words if anchor else f"{words}, no anchor")
                if dep != "none" else "-",
                "dependency": dep, "sharing": sharing, "speed": speed,
                "path": lib.phmms[HELD_OUT].path if dep != "none" else "-",
                "reference": cfg.reference, "features": cfg.features, "fit_seconds": fit_s}
        order = orderings(lib, scen)
        for group, sub in (("seen", seen), ("held_out", held), ("extrapolated", extra)):
            row = {**base, "group": group, **summarise(sub)}
            if group == "held_out":
                row.update(order)
                row.update(recognised)
            rows.append(row)
        rows += per_primitive_rows(base, seen, held)
        print(f"{protocol} seed={seed} {par}/{words}/{dep}/{sharing}/{speed}: held-out "
              f"{rows[-3]['position_error_pct']:.2f} % / {rows[-3]['duration_error_pct']:.2f} "
              f"%, seen {rows[-4]['position_error_pct']:.2f} / "
              f"{rows[-4]['duration_error_pct']:.2f}, ordered {order['durations_ordered']} "
              f"{order['marginal_ordered']}, extent {order['extent_m']} "
              f"(slope {order['extent_slope_ratio']:.2f}) [{fit_s:.1f} s]; worst "
              f"{rows[-3]['position_error_pct_max']:.2f} % ({rows[-3]['worst_position_query']})"
              f" / {rows[-3]['duration_error_pct_max']:.2f} % "
              f"({rows[-3]['worst_duration_query']})", flush=True)
    if cfg.baselines:
        from phmm_pyro.baselines import DirectGMR, NearestDemonstration

        rate = scen.rate
        for name, b in (("nearest demonstration", NearestDemonstration(data, vocab)),
                        ("direct GMR", DirectGMR(data, vocab, features=encoder, rate=rate,
                                                 seed=seed))):
            gen = baseline_generator(b)
            others = [p for p in data.primitives if p not in held_out]
            seen = evaluate(gen, scen, others, (1.0, 2.0, 3.0))
            held = evaluate(gen, scen, held_out, held_boxes)
            extra = evaluate(gen, scen, data.primitives, (0.8, 4.0, 5.0))
            base = {"protocol": protocol, "scenario": cfg.scenario, "seed": seed,
                    "parametrisation": "-", "theta_words": "-", "dependency": name,
                    "sharing": "-", "speed": "-", "path": "-", "reference": "-",
                    "features": cfg.features, "fit_seconds": np.nan}
            for group, sub in (("seen", seen), ("held_out", held), ("extrapolated", extra)):
                rows.append({**base, "group": group, **summarise(sub)})
            rows += per_primitive_rows(base, seen, held)
            print(f"{protocol} seed={seed} {name}: held-out {rows[-3]['position_error_pct']:.2f}"
                  f" % / {rows[-3]['duration_error_pct']:.2f} %, seen "
                  f"{rows[-4]['position_error_pct']:.2f} / {rows[-4]['duration_error_pct']:.2f}",
                  flush=True)
    return rows, data, lib


def per_primitive_rows(base, seen, held):
    per = pd.concat([seen, held[held.box_size <= 3.0]]).groupby("primitive")
    worst = per[["position_error_pct", "duration_error_pct"]].mean()
    return [{**base, "group": "per_primitive_worst", "n": len(worst),
             "position_error_pct": float(worst.position_error_pct.max()),
             "duration_error_pct": float(worst.duration_error_pct.max()),
             "position_error_pct_max": float(per.position_error_pct.max().max()),
             "duration_error_pct_max": float(per.duration_error_pct.max().max()),
             "worst_primitive": str(worst.position_error_pct.idxmax()),
             "worst_duration_primitive": str(worst.duration_error_pct.idxmax())}]


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    if cfg.scenario not in SCENARIOS:
        raise SystemExit(f"error: scenario must be one of {list(SCENARIOS)}, got "
                         f"{cfg.scenario!r}")
    scen = SCENARIOS[cfg.scenario]
    warnings.simplefilter("ignore", ConvergenceWarning)
    rows, regen = [], []
    out = Path(cfg.out)
    for seed in cfg.seeds:
        for protocol in cfg.protocols:
            r, data, lib = run_protocol(protocol, int(seed), cfg, scen)
            rows += r
            if cfg.regeneration and protocol == "paper":
                regen.append(regeneration_bound(lib, data, scen).assign(seed=int(seed)))
            pd.DataFrame(rows).to_csv(out, index=False)
    table = pd.DataFrame(rows)
    keys = ["protocol", "reference", "features", "parametrisation", "theta_words",
            "dependency", "sharing", "speed", "path", "group"]
    num = [c for c in table.columns if c not in keys + [
        "scenario", "seed", "worst_primitive", "worst_duration_primitive", "extent_m",
        "true_extent_m", "worst_position_query", "worst_duration_query"]]
    num = [c for c in num if pd.api.types.is_numeric_dtype(table[c]) or
           pd.api.types.is_bool_dtype(table[c])]
    g = table.groupby(keys, sort=False)[num]
    summary = g.mean().add_suffix(" mean").join(g.std(ddof=0).add_suffix(" std"))
    summary["n_seeds"] = table.groupby(keys, sort=False).size()
    summary = summary.reset_index()
    summary.to_csv(out.with_name(out.stem + "_summary.csv"), index=False)
    show = [f"{k} mean" for k in ("position_error_pct", "duration_error_pct",
                                  "position_error_pct_max")] + [
        "position_error_pct std", "duration_error_pct std"]
    with pd.option_context("display.width", 250, "display.max_columns", 30,
                           "display.max_rows", 500):
        print(summary[keys + show].round(2).to_string(index=False))
    if regen:
        reg = pd.concat(regen)
        reg.to_csv(out.with_name(out.stem + "_regeneration.csv"), index=False)
        print(reg.groupby("primitive")[["regen_vs_demo_pos_pct", "regen_vs_demo_dur_pct",
                                        "demo_vs_truth_pos_pct"]].mean().round(2))
    print(f"wrote {out} and {out.with_name(out.stem + '_summary.csv')}")


if __name__ == "__main__":
    main()
