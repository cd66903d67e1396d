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
