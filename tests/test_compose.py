"""Sentences that compose (issue 21): modifier words carry no evidence about the primitive.

The failing case of the issue: ``go behind the box left`` taught from three plain
demonstrations (box 2, no adverb; conf/data/navigation_new_primitive.yaml) beside six primitives
with full demonstrations. "fast" and "slow" were seen with every primitive but the new one, and
``go behind the box left fast`` named ``go behind the box right`` (p = 0.46).
"""

import numpy as np
import pytest

from phmm_pyro.data import ADVERBS, LASA_SHAPES, make_navigation_dataset
from phmm_pyro.language import Vocabulary, make_language_model, tokenize

NEW = "go behind the box left"
KINDS = ["latent", "naive"]


def _pairs(dataset):
    return [d.primitive for d in dataset], [d.sentence for d in dataset]


def _few_demo(symbols, sentences, new, n=3):
    """``new`` keeps its first ``n`` plain sentences (the sentence equal to its name)."""
    out, kept = ([], []), 0
    for sym, sen in zip(symbols, sentences, strict=True):
        if sym == new:
            if sen != new or kept == n:
                continue
            kept += 1
        out[0].append(sym)
        out[1].append(sen)
    assert kept == n
    return out


@pytest.fixture(scope="module")
def few_demo():
    """The (primitive, sentence) pairs of the new-primitive scenario, as the config builds
    them (few_demo_dataset with 3 demos in box 2)."""
    from phmm_pyro.library import few_demo_dataset

    data = few_demo_dataset(make_navigation_dataset(seed=0), primitive=NEW, n_demos=3,
                            env={"box_size": 2.0})
    symbols, sentences = _pairs(data)
    assert sorted(s for p, s in zip(symbols, sentences, strict=True) if p == NEW) == [NEW] * 3
    return symbols, sentences


def _with_adverb(name, adverb):
    return [f"{name} {adverb}", f"{adverb} {name}"]


@pytest.mark.parametrize("kind", KINDS)
def test_new_primitive_with_known_adverb_is_recognised(few_demo, kind):
    """Every sentence of the new primitive with each adverb (after or before) names it."""
    lm = make_language_model(kind).fit(*few_demo)
    for adverb in ADVERBS[1:]:
        for sentence in _with_adverb(NEW, adverb):
            r = lm.recognize(sentence)
            assert r.best == NEW and r.probability > 0.9, (sentence, r.symbols[:2],
                                                           r.probabilities[:2])
    # the modifier cancels: the same posterior as the plain sentence
    plain = lm.recognize(NEW)
    for adverb in ADVERBS[1:]:
        r = lm.recognize(f"{NEW} {adverb}")
        np.testing.assert_allclose(r.probabilities, plain.probabilities, rtol=1e-9)


@pytest.mark.parametrize("kind", KINDS)
def test_seen_sentences_keep_their_accuracy(few_demo, navigation, kind):
    for pairs in (few_demo, _pairs(navigation)):
        lm = make_language_model(kind).fit(*pairs)
        old = make_language_model(kind, modifier_level=None).fit(*pairs)
        for sym, sen in set(zip(*pairs, strict=True)):
            r = lm.recognize(sen)
            assert r.best == sym, (sen, r.symbols[:2], r.probabilities[:2])
            assert r.probability > 0.9 or r.probability >= old.recognize(sen).probability


def test_modifiers_are_learnt_from_the_data(few_demo, navigation):
    for pairs in (few_demo, _pairs(navigation)):
        lm = make_language_model("latent").fit(*pairs)
        assert lm.modifiers_ == ("fast", "slow")
        # the vocabulary (theta's word part) keeps them
        assert {"fast", "slow"} <= set(lm.vocabulary_.words)
        assert lm.vocabulary_ == Vocabulary.from_sentences(pairs[1])
        v, _ = lm.vocabulary_.encode(f"{NEW} fast")
        assert v[lm.vocabulary_.index["fast"]] == 1.0
        # P(modifier | symbol) is one number for every symbol
        pw = np.exp(lm.word_log_prob())
        for w in lm.modifiers_:
            col = pw[:, lm.vocabulary_.index[w]]
            np.testing.assert_allclose(col, col[0], rtol=1e-12)
        np.testing.assert_allclose(pw.sum(1), 1.0, rtol=1e-12)


def test_word_with_primitive_dependent_rate_is_not_a_modifier():
    """'carefully' in half the 'turn' sentences and never elsewhere is evidence for 'turn';
    a word in every sentence of some primitives and none of others is never a modifier."""
    symbols, sentences = [], []
    for i in range(20):
        symbols += ["turn", "go", "stop"]
        fast = " fast" if i % 3 else ""
        sentences += ["turn left" + (" carefully" if i % 2 else "") + fast,
                      "go ahead" + (" carefully" if i % 10 == 0 else "") + fast,
                      "stop now" + fast]
    from phmm_pyro.language.modifiers import find_modifiers

    vocab = Vocabulary.from_sentences(sentences)
    mods = find_modifiers(symbols, sentences, ("turn", "go", "stop"), vocab)
    assert mods == ("fast",)
    lm = make_language_model("latent").fit(symbols, sentences)
    assert lm.recognize("carefully").best == "turn"


def test_a_symbol_keeps_a_word_that_names_it():
    """A word that would leave a symbol with nothing but modifiers stays an ordinary word."""
    symbols = ["a"] * 4 + ["b"] * 4 + ["c"] * 4
    sentences = ["fast", "slow", "fast", "slow",
                 "go fast", "go slow", "go", "go fast",
                 "turn slow", "turn fast", "turn", "turn slow"]
    from phmm_pyro.language.modifiers import find_modifiers

    vocab = Vocabulary.from_sentences(sentences)
    assert find_modifiers(symbols, sentences, ("a", "b", "c"), vocab) == ()
    with pytest.raises(ValueError, match="modifier level"):
        find_modifiers(symbols, sentences, ("a", "b", "c"), vocab, level=0.0)


@pytest.mark.parametrize("kind", KINDS)
def test_no_modifier_no_change(kind):
    """Sentences without optional words (the LASA names): exactly the models of before."""
    names = list(LASA_SHAPES)
    lm = make_language_model(kind).fit(names, names)
    old = make_language_model(kind, modifier_level=None).fit(names, names)
    assert lm.modifiers_ == ()
    np.testing.assert_array_equal(lm.word_log_prob(), old.word_log_prob())


def _perturbed(names, adverbs, n_per):
    """Each name with every adverb (and none) in turn, ``n_per`` sentences each."""
    symbols, sentences = [], []
    forms = [None, *adverbs]
    for name in names:
        for i in range(n_per):
            a = forms[i % len(forms)]
            symbols.append(name)
            sentences.append(name if a is None else f"{name} {a}")
    return symbols, sentences


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("scenario", ["lasa", "reach3d"])
def test_perturbed_sentence_sets(kind, scenario):
    """Other primitives' names with other adverbs: LASA's shape names with adverbs of size
    and speed, and the 3-D reach scenario's sentences; one primitive taught from plain
    sentences only. Seen sentences recognised, the new one with every adverb too."""
    if scenario == "lasa":
        adverbs = ["fast", "slow", "big", "small"]
        symbols, sentences = _perturbed(LASA_SHAPES, adverbs, 15)
        new = "Sine"
    else:
        from phmm_pyro.scenarios.reach3d import make_reach_dataset

        symbols, sentences = _pairs(make_reach_dataset(seed=0))
        adverbs, new = ["fast", "slow"], "reach over the obstacle"
    symbols, sentences = _few_demo(symbols, sentences, new)
    lm = make_language_model(kind).fit(symbols, sentences)
    assert set(lm.modifiers_) == set(adverbs)
    for sym, sen in set(zip(symbols, sentences, strict=True)):
        assert lm.recognize(sen).best == sym, sen
    # With every adverb, as sure as the plain name (the adverb cancels). The latent model
    # is sure of the plain name; the naive one, with 30 names of which one has 3 sentences
    # and the others 15, gives the plain 'sine' only p = 0.43 (its add-alpha smoothing and
    # the prior: not a matter of modifiers).
    plain = lm.recognize(new)
    assert plain.best == new
    assert plain.probability > (0.9 if kind == "latent" or scenario == "reach3d" else 0.4)
    for adverb in adverbs:
        for sentence in _with_adverb(new, adverb):
            r = lm.recognize(sentence)
            assert r.best == new, (sentence, r.symbols[:2], r.probabilities[:2])
            assert r.probability == pytest.approx(plain.probability, rel=1e-9)
    # the names' words stay informative: a name alone, in another order
    words = tokenize(new)
    assert lm.recognize(" ".join(reversed(words)) + f" {adverbs[0]}").best == new


def test_modifier_state_round_trip(few_demo):
    import json

    lm = make_language_model("latent").fit(*few_demo)
    assert lm.p_latent_given_symbol_.shape[1] == lm.n_latent_ + 1
    arrays, meta = lm.state_dict()
    back = type(lm).from_state(arrays, json.loads(json.dumps(meta)))
    assert back.modifiers_ == lm.modifiers_
    np.testing.assert_array_equal(back.word_log_prob(), lm.word_log_prob())
    with pytest.raises(ValueError, match="modifiers: expected distinct vocabulary words"):
        type(lm).from_state(arrays, dict(meta, modifiers=["quickly"]))
    # a file written before modifiers (no "modifiers" entry) of a model without them loads
    old = make_language_model("latent", modifier_level=None).fit(*few_demo)
    arrays, meta = old.state_dict()
    meta.pop("modifiers")
    assert type(old).from_state(arrays, meta).modifiers_ == ()
