"""A large vocabulary costs at most linearly: the dependency sees only the words that recur,
and the model file stores the training theta's non-zero entries only."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from phmm_pyro.data import Demonstration, DemonstrationSet, make_navigation_dataset
from phmm_pyro.parametrisation import ThetaDesign
from phmm_pyro.parametrisation.design import (
    MIN_WORD_DEMOS,
    informative_components,
    pack_theta,
    unpack_theta,
)
from phmm_pyro.system import MotionLanguageSystem

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def with_once_words(data, per: int = 3):
    """Every sentence gets ``per`` words of its own (each in one sentence only)."""
    out = [Demonstration(d.demo_id, d.sentence + "".join(f" u{i}x{j}" for j in range(per)),
                         d.primitive, d.t, d.pos, d.env) for i, d in enumerate(data)]
    return DemonstrationSet(out)


@pytest.fixture(scope="module")
def small_navigation():
    return make_navigation_dataset(seed=0, n_per_primitive=6)


def fit(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return MotionLanguageSystem.fit(data, thmm_kwargs={"max_iter": 5})


def test_informative_components_drop_words_seen_once():
    names = ["word:a", "word:b", "word:c", "env:box"]
    g1 = np.array([[1, 1, 0, 2.0], [1, 0, 0, 3.0]])
    g2 = np.array([[0, 0, 1, 0.0], [1, 1, 0, 0.0]])
    # a: 3 rows, b: 2 rows, c: 1 row; the environment is kept whatever its values
    assert informative_components([g1, g2], names) == [0, 1, 3]
    assert informative_components([g1, g2], names, min_word_demos=3) == [0, 3]
    assert informative_components([g1, g2], names, min_word_demos=1) is None
    assert informative_components([g1, g2], None) is None
    with pytest.raises(ValueError, match="theta_names"):
        informative_components([g1, g2], names[:3])


def test_design_keep_selects_columns_and_maps_given():
    theta = np.arange(12.0).reshape(3, 4)
    d = ThetaDesign("all", n_theta=4, keep=[0, 2, 3])
    np.testing.assert_array_equal(d.transform(theta), theta[:, [0, 2, 3]])
    assert d.width(4) == 3
    assert d.given([1, 2, 3]) == [1, 2]  # component 1 is not seen; 2, 3 are features 1, 2
    back = ThetaDesign.from_state(d.state_dict())
    assert back.keep == [0, 2, 3]
    assert "keep" not in ThetaDesign("all", n_theta=4).state_dict()  # older files unchanged
    assert ThetaDesign.from_state({"mode": "all", "modifiers": [], "naming": [],
                                   "n_theta": 4}).keep is None
    with pytest.raises(ValueError, match="keep"):
        ThetaDesign("all", n_theta=4, keep=[3, 1])


def test_pack_theta_round_trip_and_refusals():
    rng = np.random.default_rng(0)
    sparse = np.zeros((20, 300))
    sparse[rng.integers(0, 20, 40), rng.integers(0, 300, 40)] = 1.0
    sparse[:, -1] = rng.normal(size=20)  # an environment column, never zero
    packed = pack_theta(sparse)
    assert "theta" not in packed and packed["theta_entries"].dtype == np.float64
    np.testing.assert_array_equal(unpack_theta(packed)["theta"], sparse)
    dense = rng.normal(size=(5, 4))
    assert pack_theta(dense).keys() == {"theta"}
    bad = dict(packed, theta_entries=packed["theta_entries"] + [[0, 0.5, 0]])
    with pytest.raises(ValueError, match="theta_entries"):
        unpack_theta(bad)
    outside = dict(packed, theta_shape=np.array([20.0, 10.0]))
    with pytest.raises(ValueError, match="theta_entries"):
        unpack_theta(outside)
    with pytest.raises(ValueError, match="theta_shape"):
        unpack_theta(dict(packed, theta_shape=np.array([-1.0, 3.0])))


def test_navigation_words_all_reach_the_dependency(small_navigation):
    """Every navigation word recurs: the design is the identity (files as before)."""
    system = fit(small_navigation)
    for p in system.library.phmms.values():
        assert p.design.keep is None
        assert p.dependency.n_theta_ == len(system.library.theta_names)


def test_once_words_are_left_out_and_the_file_round_trips(small_navigation, tmp_path):
    data = with_once_words(small_navigation)
    system = fit(data)
    names = system.library.theta_names
    p = next(iter(system.library.phmms.values()))
    seen = [names[i] for i in p.design.keep]
    assert not any(n.startswith("word:u") for n in seen)
    base = fit(small_navigation)
    assert seen == base.library.theta_names  # the recurring words and the environment
    assert p.dependency.n_theta_ == len(seen) < len(names)
    support = sum(np.count_nonzero(q.theta_, axis=0) for q in system.library.phmms.values())
    assert all(support[names.index(n)] >= MIN_WORD_DEMOS for n in seen if n.startswith("word:"))
    # a one-off word in a query does not move the motion: the dependency never saw it
    lib = system.library
    a = lib.generate("turn left", lib.theta("turn left", {"box_size": 2.0})[0]).positions
    b = lib.generate("turn left", lib.theta("turn left u3x0", {"box_size": 2.0})[0]).positions
    np.testing.assert_array_equal(a, b)
    path = system.save(tmp_path / "m.safetensors")
    back = MotionLanguageSystem.load(path)
    q = next(iter(back.library.phmms.values()))
    assert q.design.keep == p.design.keep
    np.testing.assert_array_equal(q.theta_, p.theta_)
    np.testing.assert_allclose(back.generate("go straight fast", {"box_size": 1.5}).positions,
                               system.generate("go straight fast", {"box_size": 1.5}).positions,
                               rtol=0, atol=1e-12)


def test_theta_words_modifiers_leave_out_once_words(small_navigation):
    def modifiers(data):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            system = MotionLanguageSystem.fit(data, thmm_kwargs={"max_iter": 3},
                                              phmm_kwargs={"theta_words": "modifiers"})
        names = system.library.theta_names
        p = next(iter(system.library.phmms.values()))
        return sorted(names[i] for i in p.design.modifiers)

    once = modifiers(with_once_words(small_navigation, per=2))
    assert "env:box_size" in once and "word:fast" in once
    assert once == modifiers(small_navigation)


@pytest.mark.slow
def test_bench_vocabulary_system_scales_linearly(monkeypatch):
    """The benchmark's whole fit at 10,000 words: within a minute, a file of a few MB."""
    monkeypatch.syspath_prepend(str(BENCH))
    import bench_vocabulary

    small, large = (bench_vocabulary.system_child(v) for v in (1000, 10000))
    assert large["vocabulary"] >= 10000 and large["fit_cpu_s"] < 60 and large["file_mb"] < 8
    assert large["file_mb"] < 12 * small["file_mb"]  # 10x the words: ~10x the bytes, not 100x
    assert large["dependency_theta"] < 200 < large["theta"]
    del sys.modules["bench_vocabulary"]
