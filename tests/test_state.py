"""Each class owns its state: state_dict / from_state round trips, and versioned files."""

import warnings

import numpy as np
import pytest
import torch

from phmm_pyro import ModelFileError, MotionLanguageSystem, TimeBasedHMM
from phmm_pyro.models import ConvergenceWarning
from phmm_pyro.phmm import ParametricHMM


def _seqs(rng, n=6, T=40):
    return [np.column_stack([np.arange(T) * 0.05, np.sin(np.linspace(0, 3, T))[:, None]
                             + 0.05 * rng.normal(size=(T, 2))]) for _ in range(n)]


@pytest.fixture
def fitted(rng):
    seqs = _seqs(rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return TimeBasedHMM(n_states=3, max_iter=5, backend="pyro").fit(seqs), seqs


def test_thmm_state_round_trip(fitted):
    m, seqs = fitted
    arrays, meta = m.state_dict()
    assert set(arrays) == {"trans", "weights", "means", "covs"}
    back = TimeBasedHMM.from_state(arrays, meta)
    assert back.backend == "pyro" and back.n_states == 3
    np.testing.assert_array_equal(back.score_samples(seqs), m.score_samples(seqs))
    for a, b in zip(back.params_, m.params_, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    with pytest.raises(ValueError, match="means: expected shape"):
        TimeBasedHMM.from_state(dict(arrays, means=arrays["means"][:, :, :1]), meta)


def test_new_fitted_attribute_cannot_be_lost(fitted):
    m, _ = fitted
    m.extra_ = 1.0
    with pytest.raises(RuntimeError, match="does not store \\['extra_'\\]"):
        m.state_dict()


def test_phmm_state_round_trip(fitted, rng):
    from phmm_pyro.dependency import LinearDependency

    m, seqs = fitted
    theta = rng.normal(size=(len(seqs), 2))
    p = ParametricHMM(m, relevance=2.0).fit(seqs, theta, LinearDependency())
    arrays, meta = p.state_dict()
    back = ParametricHMM.from_state(arrays, meta).set_dependency(p.dependency)
    q = back.parameters(theta[:2]).params
    for a, b in zip(q, p.parameters(theta[:2]).params, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=0)
    p.new_ = 0
    with pytest.raises(RuntimeError, match="new_"):
        p.state_dict()


def test_format_1_file_refused_with_a_clear_error(tmp_path):
    from safetensors.numpy import save_file

    from phmm_pyro.system import FORMAT, FORMAT_VERSION

    assert FORMAT_VERSION == 2
    path = tmp_path / "old.safetensors"
    save_file({"x": np.zeros(1)}, str(path), metadata={"format": FORMAT,
                                                       "format_version": "1", "meta": "{}"})
    with pytest.raises(ModelFileError, match="written by format 1"):
        MotionLanguageSystem.load(path)


# Dependency models, language models and encoders own their state too -----------------------

def _json(meta):
    """The metadata as the model file reads it back (JSON), so the round trip is honest."""
    import json

    return json.loads(json.dumps(meta))


def _fitted_attrs(obj):
    return sorted(k for k in vars(obj) if k.endswith("_") and not k.startswith("_"))


def _assert_same_state(a, b):
    assert _fitted_attrs(a) == _fitted_attrs(b)
    for k in _fitted_attrs(a):
        x, y = getattr(a, k), getattr(b, k)
        if x is None or isinstance(x, str | int | float | list | tuple):
            assert x == y, k
        elif hasattr(x, "words"):  # Vocabulary
            assert x == y, k
        else:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=k)


DEPENDENCIES = {
    "gmm": lambda: __import__("phmm_pyro.dependency").dependency.GMMDependency(
        n_components=3, max_iter=20),
    "gmm_groups": lambda: __import__("phmm_pyro.dependency").dependency.make_dependency(
        "gmm_groups"),
    "linear": lambda: __import__("phmm_pyro.dependency").dependency.LinearDependency(alpha=0.1),
    "none": lambda: __import__("phmm_pyro.dependency").dependency.NoDependency(),
}


@pytest.fixture(params=sorted(DEPENDENCIES))
def dependency(request, rng):
    theta = rng.normal(size=(12, 3))
    f = theta @ rng.normal(size=(3, 4)) + 0.1 * rng.normal(size=(12, 4))
    groups = np.repeat(["a", "b", "c"], 4)
    dep = DEPENDENCIES[request.param]().fit(theta, f, groups=groups)
    return dep, theta + 0.3 * rng.normal(size=theta.shape)


def test_dependency_state_round_trip(dependency):
    dep, query = dependency
    arrays, meta = dep.state_dict()
    back = type(dep).from_state(arrays, _json(meta))
    _assert_same_state(dep, back)
    for given in (None, [0, 2], []):
        np.testing.assert_array_equal(back.predict(query, given), dep.predict(query, given))
    if dep.kind == "gmm":
        np.testing.assert_array_equal(back.responsibilities(query, [1]),
                                      dep.responsibilities(query, [1]))
        assert back.group_weights(query) == dep.group_weights(query)


def test_dependency_state_shape_and_value_errors(dependency):
    dep, _ = dependency
    arrays, meta = dep.state_dict()
    for key, a in arrays.items():
        # The GMM's weights set the number of components: fewer weights than means is
        # reported on the means.
        name = "means" if key == "weights" else key
        with pytest.raises(ValueError, match=f"{name}: expected shape"):
            type(dep).from_state(dict(arrays, **{key: a[..., :-1]}), meta)
        bad = a.copy()
        bad.flat[0] = np.nan
        with pytest.raises(ValueError, match=f"{key}: contains NaN"):
            type(dep).from_state(dict(arrays, **{key: bad}), meta)
    with pytest.raises(ValueError, match="missing tensor 'theta_max'"):
        type(dep).from_state({k: v for k, v in arrays.items() if k != "theta_max"}, meta)


def test_dependency_new_fitted_attribute_cannot_be_lost(dependency):
    dep, _ = dependency
    dep.extra_ = np.zeros(2)
    with pytest.raises(RuntimeError, match="does not store \\['extra_'\\]"):
        dep.state_dict()


def test_unfitted_dependency_has_no_state():
    from phmm_pyro.dependency import LinearDependency

    with pytest.raises(RuntimeError, match="not fitted"):
        LinearDependency().state_dict()


PAIRS = (["go", "go", "turn", "turn", "stop"],
         ["go forward", "move forward fast", "turn left", "turn to the left", "stop now"])


@pytest.fixture(params=["latent", "naive"])
def language_model(request):
    from phmm_pyro.language import make_language_model

    return make_language_model(request.param).fit(*PAIRS)


def test_language_state_round_trip(language_model):
    lm = language_model
    arrays, meta = lm.state_dict()
    back = type(lm).from_state(arrays, _json(meta))
    _assert_same_state(lm, back)
    np.testing.assert_array_equal(back.word_log_prob(), lm.word_log_prob())
    for sentence in ("turn forward", "stop fast now", "move"):
        a, b = back.recognize(sentence), lm.recognize(sentence)
        assert a.symbols == b.symbols
        np.testing.assert_array_equal(a.probabilities, b.probabilities)


def test_language_state_shape_errors(language_model):
    lm = language_model
    arrays, meta = lm.state_dict()
    for key, a in arrays.items():
        with pytest.raises(ValueError, match=f"{key}: expected shape"):
            type(lm).from_state(dict(arrays, **{key: a[:-1]}), meta)
    for v in (np.nan, np.inf):
        bad = arrays["log_pw"].copy()
        bad[0, 0] = v
        with pytest.raises(ValueError, match="log_pw: contains NaN or inf"):
            type(lm).from_state(dict(arrays, log_pw=bad), meta)
    # log P(w | symbol) = -inf is a word never seen with a symbol (smoothing=0): allowed
    never = arrays["log_pw"].copy()
    never[0, 0] = -np.inf
    assert np.isneginf(type(lm).from_state(dict(arrays, log_pw=never), meta).log_pw_[0, 0])
    bad = arrays["log_prior"].copy()
    bad[0] = -np.inf
    with pytest.raises(ValueError, match="log_prior: contains NaN or inf"):
        type(lm).from_state(dict(arrays, log_prior=bad), meta)
    with pytest.raises(ValueError, match="symbols: expected a non-empty list of distinct"):
        type(lm).from_state(arrays, dict(meta, symbols=["go", "go", "stop"]))
    other = "naive" if meta["kind"] == "latent" else "latent"
    with pytest.raises(ValueError, match=f"of a {other!r} language model"):
        type(lm).from_state(arrays, dict(meta, kind=other))


def test_language_new_fitted_attribute_cannot_be_lost(language_model):
    language_model.extra_ = 1
    with pytest.raises(RuntimeError, match="does not store \\['extra_'\\]"):
        language_model.state_dict()


def test_bigram_state_round_trip_shape_error_and_new_attribute():
    from phmm_pyro.language import BigramModel

    b = BigramModel(alpha=0.2).fit(PAIRS[1])
    arrays, meta = b.state_dict()
    back = BigramModel.from_state(arrays, _json(meta))
    _assert_same_state(b, back)
    for sentence in ("turn left fast", "zig zag", "stop"):
        assert back.log_prob(sentence) == b.log_prob(sentence)
    with pytest.raises(ValueError, match="bigram counts have shape"):
        BigramModel.from_state({"counts": arrays["counts"][:-1]}, meta)
    with pytest.raises(ValueError, match="bigram counts contain NaN"):
        BigramModel.from_state({"counts": arrays["counts"] * np.nan}, meta)
    b.extra_ = 1
    with pytest.raises(RuntimeError, match="does not store \\['extra_'\\]"):
        b.state_dict()


@pytest.mark.parametrize("make", [
    lambda: __import__("phmm_pyro.invariants").invariants.InvariantEncoder("heading", 0.3),
    lambda: __import__("phmm_pyro.invariants").invariants.InvariantEncoder(
        "curvature", None, moving_fraction=0.1),
    lambda: __import__("phmm_pyro.invariants").invariants.PositionEncoder(smoothing=0.2),
], ids=["heading", "curvature", "position"])
def test_encoder_state(make, rng):
    enc = make()
    arrays, meta = enc.state_dict()
    assert arrays == {}
    back = type(enc).from_state(arrays, _json(meta))
    assert back == enc
    t = np.linspace(0, 2, 60)
    xy = np.column_stack([np.cos(t), np.sin(2 * t)]) + 0.001 * rng.normal(size=(60, 2))
    a, b = back.encode(t, xy), enc.encode(t, xy)
    np.testing.assert_array_equal(a.values, b.values)
    np.testing.assert_array_equal(a.start, b.start)
    with pytest.raises(ValueError, match="has no tensors"):
        type(enc).from_state({"x": np.zeros(2)}, meta)
    with pytest.raises(ValueError, match="smoothing: expected a finite number"):
        type(enc).from_state({}, dict(meta, smoothing=float("nan")))
    with pytest.raises(ValueError, match="unknown .* settings \\['window'\\]"):
        type(enc).from_state({}, dict(meta, window=3))
    object.__setattr__(enc, "extra_", 1)
    with pytest.raises(RuntimeError, match="does not store \\['extra_'\\]"):
        enc.state_dict()


def test_serialization_prefixes_and_model_file_errors(rng):
    from phmm_pyro.dependency import GMMDependency
    from phmm_pyro.language import make_language_model
    from phmm_pyro.serialization import (
        dependency_from_state,
        dependency_state,
        language_from_state,
        language_state,
    )

    theta, f = rng.normal(size=(10, 2)), rng.normal(size=(10, 3))
    dep = GMMDependency(n_components=2, max_iter=5).fit(theta, f)
    arrays, meta = dependency_state(dep, "dependency/0")
    assert all(k.startswith("dependency/0/") for k in arrays)
    back = dependency_from_state(arrays, meta, "dependency/0")
    np.testing.assert_array_equal(back.predict(theta), dep.predict(theta))
    bad = dict(arrays, **{"dependency/0/covs": arrays["dependency/0/covs"][:1]})
    with pytest.raises(ModelFileError, match="dependency/0: covs: expected shape"):
        dependency_from_state(bad, meta, "dependency/0")
    with pytest.raises(ModelFileError, match="dependency/0: unknown dependency model 'mlp'"):
        dependency_from_state(arrays, dict(meta, kind="mlp"), "dependency/0")
    lm = make_language_model("naive").fit(*PAIRS)
    la, lmeta = language_state(lm, "language")
    with pytest.raises(ModelFileError, match="language: missing tensor 'log_pw'"):
        language_from_state({"language/log_prior": la["language/log_prior"]}, lmeta,
                            "language")
