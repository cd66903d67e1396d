"""Cross-validation by held-out demonstration: the folds, and each figure against an
independent recomputation."""

import warnings

import numpy as np
import pytest

from phmm_pyro import MotionLanguageSystem
from phmm_pyro.data import Demonstration, DemonstrationSet, make_navigation_dataset
from phmm_pyro.evaluation import (
    CV_METRICS,
    cross_validate,
    path_length,
    resample_by_arc_length,
    stratified_folds,
    trajectory_errors,
)
from phmm_pyro.models import ConvergenceWarning


def test_stratified_folds_by_demo_within_each_primitive():
    data = make_navigation_dataset(seed=0, n_per_primitive=7)
    folds = stratified_folds(data, n_folds=3, seed=1)
    prims = np.array([d.primitive for d in data])
    for p in data.primitives:
        counts = np.bincount(folds[prims == p], minlength=3)
        assert counts.sum() == 7 and counts.max() - counts.min() <= 1, (p, counts)
    np.testing.assert_array_equal(folds, stratified_folds(data, n_folds=3, seed=1))
    assert not np.array_equal(folds, stratified_folds(data, n_folds=3, seed=2))
    with pytest.raises(ValueError, match="cv_folds must be >= 2"):
        stratified_folds(data, n_folds=1)


def test_small_primitives_are_never_emptied():
    t = np.linspace(0, 1, 20)
    demos = [Demonstration(f"{p}{i}", p, p, t, np.column_stack([t, t * k]))
             for k, (p, n) in enumerate([("a", 1), ("b", 2), ("c", 6)]) for i in range(n)]
    folds = stratified_folds(DemonstrationSet(demos), n_folds=5)
    assert folds[0] == -1  # a single demo stays in training
    assert len(set(folds[1:3])) == 2  # two demos: two different folds
    assert sorted(folds[3:]) [0] >= 0


def test_arc_length_resampling_any_dimension():
    xyz = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 2.0]])
    r = resample_by_arc_length(xyz, 4)
    np.testing.assert_allclose(r, [[0, 0, 0], [1, 0, 0], [1, 0, 1], [1, 0, 2]])
    assert path_length(xyz) == pytest.approx(3.0)
    e = trajectory_errors(xyz + [0, 0.3, 0], 2.0, xyz, 4.0)
    assert e["position_error_pct"] == pytest.approx(10.0)
    assert e["endpoint_error_m"] == pytest.approx(0.3)
    assert e["duration_error_pct"] == pytest.approx(50.0)
    with pytest.raises(ValueError, match="different dimension"):
        trajectory_errors(xyz[:, :2], 1.0, xyz, 1.0)


@pytest.fixture(scope="module")
def small_cv():
    data = make_navigation_dataset(seed=4, n_per_primitive=6).select(
        ["turn left", "go straight", "go behind the box left"])
    fitted = []

    def fit(ds):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            s = MotionLanguageSystem.fit(ds, n_states=4, dependency="linear",
                                         sharing="per_primitive", thmm_kwargs={"max_iter": 20})
        fitted.append((ds, s))
        return s

    return data, cross_validate(data, fit, n_folds=3, seed=0), fitted


def test_cross_validation_holds_out_every_demo_once(small_cv):
    data, cv, fitted = small_cv
    assert len(fitted) == 3 and len(cv.table) == len(data)
    assert sorted(cv.table.demo_id) == sorted(d.demo_id for d in data)
    for (train, _), f in zip(fitted, range(3), strict=True):
        held = set(cv.table.demo_id[cv.table.fold == f])
        assert held and not held & {d.demo_id for d in train}  # never trained on
    block = cv.to_dict()
    assert block["n_folds"] == 3 and block["n_held_out"] == len(data)
    assert set(CV_METRICS) <= set(block) and set(block["per_primitive"]) == set(data.primitives)
    for k in CV_METRICS:
        assert np.isfinite(block[k]), k
        assert block[k] == pytest.approx(cv.table[k].mean())


def test_cross_validation_figures_recomputed_independently(small_cv):
    """Each figure of one held-out demo, recomputed from the fold's system by hand."""
    data, cv, fitted = small_cv
    row = cv.table.iloc[4]
    demo = next(d for d in data if d.demo_id == row.demo_id)
    system = fitted[int(row.fold)][1]
    lib = system.library
    theta, _ = lib.theta(demo.sentence, demo.env)
    m = lib.generate(demo.primitive, theta)
    # position error: equal-arc-length points, mean distance over the demo's path length
    a = resample_by_arc_length(m.xy, 200)
    b = resample_by_arc_length(demo.xy, 200)
    length = np.linalg.norm(np.diff(demo.xy, axis=0), axis=1).sum()
    assert row.position_error_pct == pytest.approx(
        100 * np.linalg.norm(a - b, axis=1).mean() / length)
    assert row.duration_error_pct == pytest.approx(
        100 * abs(m.duration - demo.duration) / demo.duration)
    assert row.endpoint_error == pytest.approx(np.linalg.norm(m.xy[-1] - demo.xy[-1]))
    seq = np.column_stack([demo.t, lib.encoder.encode(demo.t, demo.xy).values])
    phmm = lib.phmms[demo.primitive]
    ll = phmm.thmm.score_under(seq, phmm.parameters(theta[None]).params)[0]
    assert row.log_likelihood_per_sample == pytest.approx(ll / len(demo))
    said = system.language_model.recognize(demo.sentence).best
    assert row.sentence_recognition_pct == 100.0 * (said == demo.primitive)
    best = max(lib.primitives, key=lambda p: lib.phmms[p].thmm.score(seq))
    assert row.motion_recognition_pct == 100.0 * (best == demo.primitive)
    # and the held-out errors are those of a working system, not of noise (chance: 33 %)
    assert cv.overall["position_error_pct"] < 10 and cv.overall["motion_recognition_pct"] > 70
