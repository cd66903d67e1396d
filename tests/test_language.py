import collections
import itertools

import numpy as np
import pytest

from phmm_pyro.data import PRIMITIVES
from phmm_pyro.language import (
    BigramModel,
    MotionLanguageModel,
    NaiveBayesLanguageModel,
    Vocabulary,
    make_language_model,
    tokenize,
)


@pytest.fixture(scope="module")
def pairs(navigation):
    return [d.primitive for d in navigation], [d.sentence for d in navigation]


def test_tokenize():
    assert tokenize("Go behind the box, LEFT!  slow.") == ["go", "behind", "the", "box", "left",
                                                           "slow"]
    with pytest.raises(ValueError, match="empty sentence"):
        tokenize("   ")
    with pytest.raises(ValueError, match="empty sentence"):
        tokenize("?!")
    with pytest.raises(TypeError, match="must be text"):
        tokenize(42)
    with pytest.raises(TypeError, match="must be text"):
        tokenize(["go", "left"])


def test_vocabulary_and_word_vector(pairs):
    vocab = Vocabulary.from_sentences(pairs[1])
    assert set(vocab.words) == {"go", "straight", "turn", "right", "left", "to", "the", "of",
                                "box", "behind", "fast", "slow"}
    v, unknown = vocab.encode("go behind the box left, quickly")
    assert unknown == ["quickly"]
    assert vocab.decode(v) == sorted(["go", "behind", "the", "box", "left"])
    assert v.sum() == 5 and set(np.unique(v)) == {0.0, 1.0}
    assert Vocabulary.from_dict(vocab.to_dict()) == vocab


@pytest.mark.parametrize("kind", ["latent", "naive"])
def test_recognition_on_training_sentences_and_variants(pairs, kind):
    model = make_language_model(kind).fit(*pairs)
    for sym, sen in set(zip(*pairs, strict=True)):
        r = model.recognize(sen)
        assert r.best == sym, (sen, r.symbols[:2], r.probabilities[:2])
        assert r.probabilities.sum() == pytest.approx(1.0, abs=1e-12)
        assert np.all(np.diff(r.probabilities) <= 0)
    variants = {
        "go slow behind the box left": "go behind the box left",
        "fast turn left": "turn left",
        "slow go straight": "go straight",
        "behind the box right go fast": "go behind the box right",
        "go fast to the right of the box": "go to the right of the box",
        "left of the box go to slow": "go to the left of the box",
        "right turn": "turn right",
    }
    for sentence, sym in variants.items():
        assert model.recognize(sentence).best == sym, sentence
    # every word order of a training sentence
    for perm in itertools.permutations("go to the left of the box".split()):
        assert model.recognize(" ".join(perm)).best == "go to the left of the box"


@pytest.mark.parametrize("kind", ["latent", "naive"])
def test_unknown_words_reported_and_errors(pairs, kind):
    model = make_language_model(kind).fit(*pairs)
    r = model.recognize("please turn left now")
    assert r.best == "turn left" and r.unknown_words == ("please", "now")
    with pytest.raises(ValueError, match="empty sentence"):
        model.recognize("")
    with pytest.raises(ValueError, match="no known word"):
        model.recognize("fly upwards")
    with pytest.raises(TypeError, match="must be text"):
        model.recognize(None)
    with pytest.raises(ValueError, match="unknown language model"):
        make_language_model("transformer")


def test_motion_language_em_monotone_and_seeded(pairs):
    a = MotionLanguageModel(n_latent=6, n_restarts=3, seed=4).fit(*pairs)
    h = np.array(a.history_)
    assert len(h) > 5 and np.all(np.diff(h) >= -1e-9 * np.abs(h[1:]))
    assert max(a.log_likelihoods_) == pytest.approx(h[-1])
    b = MotionLanguageModel(n_latent=6, n_restarts=3, seed=4).fit(*pairs)
    np.testing.assert_array_equal(a.word_log_prob(), b.word_log_prob())
    c = MotionLanguageModel(n_latent=6, n_restarts=3, seed=5).fit(*pairs)
    assert not np.array_equal(a.word_log_prob(), c.word_log_prob())
    # a distribution over words for every symbol
    np.testing.assert_allclose(np.exp(a.word_log_prob()).sum(1), 1.0)
    np.testing.assert_allclose(a.p_latent_given_symbol_.sum(1), 1.0)


def test_naive_bayes_closed_form(pairs):
    # Without modifiers: add-alpha word frequencies per symbol.
    model = NaiveBayesLanguageModel(alpha=0.5, modifier_level=None).fit(*pairs)
    assert model.modifiers_ == ()
    j = model.symbols_.index("turn left")
    n_turn_left = sum(1 for s in pairs[0] if s == "turn left")
    # 'turn' appears once in each of the 25 'turn left' sentences
    words_total = sum(len(tokenize(sen)) for sym, sen in zip(*pairs, strict=True)
                      if sym == "turn left")
    expected = (n_turn_left + 0.5) / (words_total + 0.5 * len(model.vocabulary_))
    assert np.exp(model.word_log_prob()[j, model.vocabulary_.index["turn"]]) == \
        pytest.approx(expected)


def test_naive_bayes_closed_form_with_modifiers(pairs):
    """The adverbs are modifiers: one probability M q(w) for every symbol, the ordinary
    words add-alpha frequencies among ordinary words, times 1 - M (counted here by hand)."""
    model = NaiveBayesLanguageModel(alpha=0.5).fit(*pairs)
    assert model.modifiers_ == ("fast", "slow")
    tokens = [(sym, w) for sym, sen in zip(*pairs, strict=True) for w in tokenize(sen)]
    n_mod = {m: sum(w == m for _, w in tokens) for m in ("fast", "slow")}
    share = sum(n_mod.values()) / len(tokens)
    ordinary = [(sym, w) for sym, w in tokens if w not in n_mod]
    n_turn = sum(1 for sym, w in ordinary if sym == "turn left" and w == "turn")
    n_total = sum(1 for sym, _ in ordinary if sym == "turn left")
    V = len(model.vocabulary_)
    j, pw = model.symbols_.index("turn left"), np.exp(model.word_log_prob())
    assert pw[j, model.vocabulary_.index["turn"]] == pytest.approx(
        (1 - share) * (n_turn + 0.5) / (n_total + 0.5 * (V - 2)), rel=1e-12)
    q_fast = (n_mod["fast"] + 0.5) / (sum(n_mod.values()) + 2 * 0.5)
    np.testing.assert_allclose(pw[:, model.vocabulary_.index["fast"]], share * q_fast,
                               rtol=1e-12)


def test_bigram_prefers_training_sentences_over_shuffles(pairs, rng):
    bigram = BigramModel(alpha=0.1).fit(pairs[1])
    for sentence in sorted(set(pairs[1])):
        words = tokenize(sentence)
        lp = bigram.log_prob(sentence)
        assert np.isfinite(lp)
        for _ in range(20):
            shuffled = list(rng.permutation(words))
            if shuffled == words:
                continue
            assert bigram.log_prob(" ".join(shuffled)) < lp, (sentence, shuffled)


def test_bigram_is_a_distribution(pairs):
    bigram = BigramModel(alpha=0.3).fit(pairs[1])
    np.testing.assert_allclose(np.exp(bigram.log_prob_).sum(1), 1.0)
    # unknown words are scored through <unk>, never -inf
    assert np.isfinite(bigram.log_prob("zig zag"))
    again = BigramModel.from_dict(bigram.to_dict())
    assert again.log_prob("turn left fast") == bigram.log_prob("turn left fast")


def test_all_primitives_named(pairs):
    assert set(pairs[0]) == set(PRIMITIVES)


def test_latent_states_follow_the_number_of_primitives_at_scale():
    """35 primitives whose sentences share most words: every training sentence recognised
    (a fixed 8 latent states merges primitives; the default has one state per primitive)."""
    rng = np.random.default_rng(3)
    names = [f"shape{k}" for k in range(35)]
    verbs, adverbs = ["draw", "trace", "make", "do"], ["", "slowly", "fast", "big", "small"]
    symbols, sentences = [], []
    for k, name in enumerate(names):
        for _ in range(6):
            words = [rng.choice(verbs), name, "like", names[(k + 1) % 35], rng.choice(adverbs)]
            symbols.append(name)
            sentences.append(" ".join(w for w in words if w))
    lm = MotionLanguageModel(seed=0).fit(symbols, sentences)
    assert lm.n_latent_ == 35
    pairs = set(zip(symbols, sentences, strict=True))
    assert all(lm.recognize(s).best == p for p, s in pairs)
    assert lm.training_recognition_ == 1.0
    # the old fixed size is measurably worse on the same data (the reason for the default)
    small = MotionLanguageModel(n_latent=8, n_restarts=3, seed=0).fit(symbols, sentences)
    assert np.mean([small.recognize(s).best == p for p, s in pairs]) < 1.0


def test_latent_model_recognises_lasa_shape_names():
    from phmm_pyro.data import LASA_SHAPES
    from phmm_pyro.language import tokenize

    lm = MotionLanguageModel(seed=0).fit(list(LASA_SHAPES), list(LASA_SHAPES))
    assert len(LASA_SHAPES) >= 30 and lm.n_latent_ == len(LASA_SHAPES)
    for name in LASA_SHAPES:
        assert tokenize(name) and lm.recognize(name).best == name


def test_bigram_sparse_counts_match_counting_by_hand(pairs):
    """P(b | a) = (count(a, b) + alpha) / (count(a) + alpha |V'|), counted here directly."""
    sentences = pairs[1]
    bigram = BigramModel(alpha=0.3).fit(sentences)
    seqs = [["<s>", *tokenize(s), "</s>"] for s in sentences]
    pair = collections.Counter((a, b) for q in seqs for a, b in zip(q, q[1:], strict=False))
    first = collections.Counter(a for q in seqs for a in q[:-1])
    n_succ = len(bigram.vocabulary_) + 2  # the vocabulary, <unk>, </s>
    for a, b in [("<s>", "go"), ("go", "behind"), ("left", "fast"), ("fast", "</s>"),
                 ("turn", "box"), ("</s>", "go"), ("slow", "<unk>")]:
        expected = (pair[(a, b)] + 0.3) / (first[a] + 0.3 * n_succ)
        assert bigram.transition(a, b) == pytest.approx(np.log(expected), rel=1e-13)
    assert bigram.transition("go", "<s>") == -np.inf
    # one stored entry per distinct bigram seen, nothing quadratic
    assert len(bigram.pair_counts_) == len(pair)
    np.testing.assert_array_equal(bigram.counts_.sum(), sum(pair.values()))


def test_bigram_reads_the_dense_counts_of_older_files(pairs):
    bigram = BigramModel(alpha=0.2).fit(pairs[1])
    _, meta = bigram.state_dict()
    old = BigramModel.from_state({"counts": bigram.counts_}, meta)
    for sentence in ("go behind the box left fast", "zig zag", "turn"):
        assert old.log_prob(sentence) == bigram.log_prob(sentence)
    with pytest.raises(ValueError, match="bigram counts: negative counts"):
        BigramModel.from_state({"counts": -bigram.counts_}, meta)
    arrays, _ = bigram.state_dict()
    with pytest.raises(ValueError, match="expected int64 token indices"):
        BigramModel.from_state(dict(arrays, pairs=arrays["pairs"].astype(float)), meta)
    with pytest.raises(ValueError, match="outside"):
        BigramModel.from_state(dict(arrays, pairs=arrays["pairs"] + 1000), meta)
