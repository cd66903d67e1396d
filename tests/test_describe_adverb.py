"""describe's adverb decided by the effect coordinates' likelihood (issue 21;
docs/design.md, "Describe's adverb")."""

import warnings

import numpy as np
import pytest

from phmm_pyro import MotionLanguageSystem
from phmm_pyro.data import make_navigation_dataset
from phmm_pyro.describe import adverb_log_prob
from phmm_pyro.invariants import InvariantEncoder
from phmm_pyro.language import tokenize


def generalized(data, n_states=8):
    enc = InvariantEncoder()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return MotionLanguageSystem.fit(
            data, features=enc, dependency="gmm_groups", sharing="shared", n_states=n_states,
            phmm_kwargs={"parametrisation": "effects", "anchor": True, "speed": "pooled",
                         "kinds": list(enc.kinds(2))})


def adverb_of(sentence):
    found = [w for w in tokenize(sentence) if w in ("fast", "slow")]
    return found[0] if found else None


def test_adverb_log_prob_prefers_the_demos_own_adverb_and_is_silent_without_dependency():
    data = make_navigation_dataset(seed=0, n_per_primitive=9,
                                   primitives=("go straight", "turn left"))
    lib = generalized(data, n_states=6).library
    test = make_navigation_dataset(seed=5, n_per_primitive=9, primitives=("go straight",))
    for d in (test[0], test[4], test[8]):  # plain, fast, slow
        seq = np.column_stack([d.t, lib.encoder.encode(d.t, d.xy).values])
        sents = ["go straight", "go straight fast", "go straight slow"]
        thetas = np.stack([lib.theta(s, dict(d.env))[0] for s in sents])
        lp = adverb_log_prob(lib, "go straight", seq, thetas)
        assert lp.shape == (3,) and np.isfinite(lp).all()
        assert adverb_of(sents[int(np.argmax(lp))]) == adverb_of(d.sentence), (d.sentence, lp)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = MotionLanguageSystem.fit(data, dependency="none", n_states=6)
    seq = np.column_stack([test[0].t, plain.library.encoder.encode(test[0].t,
                                                                   test[0].xy).values])
    thetas = np.stack([plain.library.theta(s, {"box_size": 1.0})[0]
                       for s in ("go straight", "go straight fast")])
    assert adverb_log_prob(plain.library, "go straight", seq, thetas) is None


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["default", "perturbed"])
def test_describe_held_out_demonstrations_with_the_default_model(scenario):
    """The issue's bound on both scenarios: 95 % primitive, 90 % adverb (measured with the
    box estimated: 96.8 % / 100 % default, 96.8 % / 98.4 % perturbed)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from phmm_experiment import SCENARIOS

    scen = SCENARIOS[scenario]
    system = generalized(make_navigation_dataset(seed=0, cfg=scen))
    test = make_navigation_dataset(seed=11, n_per_primitive=9, cfg=scen)
    grid = np.arange(0.5, 3.51, 0.25)
    right_p = right_a = 0
    for d in test:
        r = system.describe((d.t, d.xy), unknown={"box_size": grid})
        right_p += r.primitive == d.primitive
        right_a += adverb_of(r.sentence) == adverb_of(d.sentence)
    assert right_p / len(test) >= 0.95
    assert right_a / len(test) >= 0.90
