"""The embedded navigation scenario: its generator, ground truth and the paper's figures.

Seven primitives around a square box whose size is the one environment feature
(``box_size``), with the adverbs ``slow`` / ``fast`` (docs/design.md section 8). Only this
module and :mod:`phmm_pyro.scenarios.navigation_figures` know about the box; the generic code
sees a :class:`~phmm_pyro.data.DemonstrationSet` with an environment feature.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..data.navigation import (
    ADVERBS,
    PRIMITIVES,
    box_obstacles,
    ground_truth,
    make_navigation_dataset,
)
from ..evaluation import summarise, trajectory_errors
from .base import Scenario

__all__ = ["EVALUATION_BOX_SIZES", "MASSES", "SEEN_BOX_SIZES", "NavigationScenario",
           "evaluate_baseline", "evaluate_navigation", "evaluate_queries", "with_mass"]

SEEN_BOX_SIZES = (1.0, 2.0, 3.0)
"""The box sizes of the demonstrations: queries at other sizes are ``extrapolated``."""
EVALUATION_BOX_SIZES = (0.8, 1.0, 2.0, 3.0, 4.0, 5.0)
MASSES = (0.5, 1.0, 1.5, 2.0)
"""The masses :func:`with_mass` draws from."""


def with_mass(dataset, masses=MASSES, seed: int = 0):
    """A user-style dataset with two environment features: the demos plus ``mass`` (drawn
    uniformly from ``masses``, independently of the adverb and the box, seeded), which
    slows a demo down (its time stretched by 0.7 + 0.3 * mass). The two-feature data of the
    tests and of benchmarks/env_posterior.py."""
    from ..data import Demonstration, DemonstrationSet

    rng = np.random.default_rng(seed)
    out = []
    for d in dataset:
        m = float(rng.choice(masses))
        out.append(Demonstration(d.demo_id, d.sentence, d.primitive, d.t * (0.7 + 0.3 * m),
                                 d.pos, {**d.env, "mass": m}))
    return DemonstrationSet(out)


class NavigationScenario(Scenario):
    """The synthetic navigation demonstrations (:func:`make_navigation_dataset`)."""

    name = "navigation"
    cross_validate = False  # ground truth is the better metric here; evaluate=cv turns it on

    def __init__(self, seed: int = 0, n_per_primitive: int = 25,
                 few_demo: Mapping | None = None, **kwargs):
        self.seed = int(seed)
        self.n_per_primitive = int(n_per_primitive)
        self.few_demo = None if few_demo is None else dict(few_demo)
        self.kwargs = dict(kwargs)

    def load(self):
        """The demonstrations; with ``few_demo={"primitive": ..., "n_demos": 3, "env": {...}}``
        that primitive keeps only its first plain demos in that environment (the few-demo
        protocol, :func:`~phmm_pyro.system.library.few_demo_dataset`)."""
        data = make_navigation_dataset(seed=self.seed, n_per_primitive=self.n_per_primitive,
                                       **self.kwargs)
        if self.few_demo is not None:
            from ..system.library import few_demo_dataset

            data = few_demo_dataset(data, **self.few_demo)
        return data

    def ground_truth(self, system, holdout: Sequence[str] = ()):
        lib = system.library
        if "box_size" not in lib.env_names or not set(lib.primitives) <= set(PRIMITIVES):
            return None
        table = evaluate_navigation(lib, holdout=list(holdout))
        return summarise(table).to_dict(orient="records"), table

    def paper_figures(self, system, out_dir, dataset=None, holdout: Sequence[str] = ()):
        from .navigation_figures import HELD_OUT, paper_figures

        return paper_figures(system, out_dir, holdout=list(holdout) or [HELD_OUT],
                             dataset=dataset)

    def draw_environment(self, ax, env: Mapping[str, float]) -> None:
        if "box_size" in env:
            from .navigation_figures import add_box

            add_box(ax, env["box_size"])

    def obstacles(self, env: Mapping[str, float]) -> list:
        """The box (what the four detours' demonstrations go around)."""
        return box_obstacles(env) if "box_size" in env else []

    def plot_dataset(self, dataset, path) -> None:
        from .navigation_figures import plot_dataset_figure

        plot_dataset_figure(dataset, path)


def evaluate_queries(generate, primitives, holdout=(), adverbs=None,
                     boxes=EVALUATION_BOX_SIZES):
    """Metrics of every (primitive, adverb, box size) against the scenario's ground truth.

    ``generate(primitive, sentence, env) -> (xy, duration)`` is the system under test.
    Returns a DataFrame with one row per query: primitive, adverb, box_size, group
    (``seen`` / ``held_out`` for the demonstrated box sizes, ``extrapolated`` otherwise),
    duration_s and the metrics of :func:`~phmm_pyro.evaluation.trajectory_errors`.
    """
    import pandas as pd

    adverbs = ADVERBS if adverbs is None else adverbs
    foreign = [p for p in primitives if p not in PRIMITIVES]
    if foreign:
        raise ValueError("ground-truth evaluation needs a model trained on the navigation "
                         f"scenario; these primitives are not in it: {foreign}")
    rows = []
    for p in primitives:
        for a in adverbs:
            for box in boxes:
                sentence = p if a is None else f"{p} {a}"
                xy, duration = generate(p, sentence, {"box_size": box})
                t, true_xy = ground_truth(p, a, box)
                group = ("extrapolated" if box not in SEEN_BOX_SIZES
                         else "held_out" if p in holdout else "seen")
                rows.append({"primitive": p, "adverb": a or "none", "box_size": box,
                             "group": group, "duration_s": duration,
                             **trajectory_errors(xy, duration, true_xy, t[-1])})
    return pd.DataFrame(rows)


def evaluate_navigation(library, holdout=(), adverbs=None, boxes=EVALUATION_BOX_SIZES,
                        primitives=None):
    """:func:`evaluate_queries` for a :class:`~phmm_pyro.library.PrimitiveLibrary`."""
    if "box_size" not in library.env_names:
        raise ValueError("ground-truth evaluation needs a model trained on the navigation "
                         f"scenario; this one has environment {list(library.env_names)}")

    def generate(primitive, sentence, env):
        m = library.generate(primitive, library.theta(sentence, env)[0])
        return m.xy, m.duration

    return evaluate_queries(generate, library.primitives if primitives is None else primitives,
                            holdout, adverbs, boxes)


def evaluate_baseline(baseline, holdout: Sequence[str] = (), adverbs=None,
                      boxes=EVALUATION_BOX_SIZES):
    """The table of :func:`evaluate_navigation` for a :mod:`phmm_pyro.baselines` system."""

    def generate(primitive, sentence, env):
        _, xy, duration = baseline.generate(primitive, baseline.theta(sentence, env))
        return xy, duration

    return evaluate_queries(generate, baseline.dataset.primitives, holdout, adverbs, boxes)
