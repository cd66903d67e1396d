"""Motion -> sentence on held-out generated demonstrations (different seed from training)."""

import warnings

import numpy as np
import pytest

from phmm_pyro.data import make_navigation_dataset
from phmm_pyro.describe import describe_motion
from phmm_pyro.language import BigramModel, MotionLanguageModel, tokenize
from phmm_pyro.library import fit_library
from phmm_pyro.models import ConvergenceWarning


@pytest.fixture(scope="module")
def system(navigation):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        lib = fit_library(navigation, dependency="gmm", sharing="per_primitive")
    mlm = MotionLanguageModel().fit([d.primitive for d in navigation], navigation.sentences)
    bigram = BigramModel().fit(navigation.sentences)
    sentences = {p: [d.sentence for d in navigation.by_primitive(p)]
                 for p in navigation.primitives}
    return lib, mlm, bigram, sentences


def adverb_of(words):
    found = [w for w in words if w in ("fast", "slow")]
    return found[0] if found else None


def test_describe_held_out_demonstrations(system):
    lib, mlm, bigram, sentences = system
    test = make_navigation_dataset(seed=11, n_per_primitive=9)
    grid = np.arange(0.5, 3.51, 0.25)
    right_p = right_a = 0
    box_err = []
    for d in test:
        r = describe_motion(lib, mlm, bigram, d.t, d.xy, unknown={"box_size": grid},
                            training_sentences=sentences)
        words = tokenize(r.sentence)
        assert set(words) <= set(mlm.vocabulary_.words)
        assert sum(r.probabilities.values()) == pytest.approx(1.0)
        right_p += r.primitive == d.primitive
        right_a += adverb_of(words) == adverb_of(tokenize(d.sentence))
        box_err.append(abs(r.env["box_size"] - d.env["box_size"]))
    n = len(test)
    print(f"motion -> sentence on {n} held-out demos: primitive {right_p / n:.1%}, adverb "
          f"{right_a / n:.1%}, box size error mean {np.mean(box_err):.2f} median "
          f"{np.median(box_err):.2f}")
    assert right_p / n >= 0.95
    assert right_a / n >= 0.90
    # the box size estimated from the motion alone beats the best constant guess (the middle
    # training size, 2: mean error 0.67 here). Measured: 0.61 mean, 0.50 median; the estimate
    # is weak because the box changes a detour's extent by centimetres.
    true_sizes = np.array([d.env["box_size"] for d in test])
    constant = np.mean(np.abs(true_sizes - 2.0))
    assert np.mean(box_err) < constant, (np.mean(box_err), constant)


def test_describe_known_environment_and_errors(system, navigation):
    lib, mlm, bigram, sentences = system
    d = navigation.by_primitive("turn left")[7]
    r = describe_motion(lib, mlm, bigram, d.t, d.xy, env={"box_size": 2.0},
                        training_sentences=sentences)
    assert r.primitive == "turn left" and r.env == {"box_size": 2.0}
    assert mlm.recognize(r.sentence).best == "turn left"
    with pytest.raises(ValueError, match="neither given nor to be estimated"):
        describe_motion(lib, mlm, bigram, d.t, d.xy, training_sentences=sentences)
    with pytest.raises(ValueError, match="unknown environment feature"):
        describe_motion(lib, mlm, bigram, d.t, d.xy, env={"box_size": 2.0, "height": 1.0},
                        training_sentences=sentences)
    with pytest.raises(ValueError, match="finite"):
        describe_motion(lib, mlm, bigram, d.t, d.xy, env={"box_size": float("nan")},
                        training_sentences=sentences)


@pytest.mark.slow
def test_every_description_of_the_training_demos_is_licensed(system, navigation):
    """Over all training demos, describe says only sentences the training sentences
    license, and each one names the recognised primitive with its estimated adverb."""
    from phmm_pyro.describe import licensed_sentences

    lib, mlm, bigram, sentences = system
    licensed = {p: set(licensed_sentences(sentences, p)) for p in sentences}
    grid = np.arange(0.5, 3.51, 0.5)
    said = set()
    for d in navigation:
        r = describe_motion(lib, mlm, bigram, d.t, d.xy, unknown={"box_size": grid},
                            training_sentences=sentences)
        assert r.sentence in licensed[r.primitive], (d.demo_id, r.sentence)
        said.add(r.sentence)
    assert len(navigation) == 175
    assert len(said) >= 15  # not one canned sentence: primitives x adverbs are told apart


def test_licensed_sentences_are_training_sentences_with_taught_adverbs():
    from phmm_pyro.describe import licensed_sentences

    sents = {"go left": ["go left", "go left fast", "slow go left"],
             "stop": ["stop", "stop fast"]}
    assert licensed_sentences(sents, "go left")[:3] == ["go left", "go left fast",
                                                         "slow go left"]
    # only the positions the primitive's own sentences taught: "slow" never went with "stop"
    assert set(licensed_sentences(sents, "stop")) == {"stop", "stop fast"}
    assert "go fast left" not in set(licensed_sentences(sents, "go left"))
    # a base with one variant word where this primitive was taught it, nothing else
    sents = {"turn": ["turn fast", "slow turn", "please turn"]}
    assert set(licensed_sentences(sents, "turn")) == {"turn fast", "slow turn", "please turn"}
    sents = {"turn": ["turn", "turn fast", "slow turn now"]}
    lic = set(licensed_sentences(sents, "turn"))
    assert "slow turn" in lic and "turn now" in lic and "fast turn" not in lic
