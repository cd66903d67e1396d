"""The environment posterior: MAP from any start, the Laplace pieces against independent
references, the calibration stored in the model file, describe / phmm-describe with
uncertainty, and coverage on held-out demonstrations."""

from __future__ import annotations

import json
import logging
import warnings

import numpy as np
import pytest
import torch

PRIMS = ("go behind the box left", "go to the left of the box")
SETTINGS = dict(dependency="gmm_groups", sharing="shared",
                phmm_kwargs=dict(parametrisation="effects", anchor=True, speed="pooled"))


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.data import make_navigation_dataset
    from phmm_pyro.models import ConvergenceWarning

    torch.set_num_threads(1)
    train = make_navigation_dataset(seed=0, n_per_primitive=9, primitives=PRIMS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        system = MotionLanguageSystem.fit(train, env_calibration={"max_per_primitive": 6},
                                          **SETTINGS)
    path = system.save(tmp_path_factory.mktemp("envpost") / "model.safetensors")
    return system, train, path


def _case(system, d):
    lib = system.library
    z = lib.encoder.encode(d.t, d.pos)
    seq = np.column_stack([d.t, z.values])
    words = lib.vocabulary.encode(d.sentence)[0]
    return lib.phmms[d.primitive], seq, words


def test_map_is_the_same_from_every_start(fitted):
    """The deterministic MAP (grid-seeded bounded L-BFGS) from starts across the box
    reaches one value, the maximum of a fine grid (an independent search); the batched
    Newton search of the calibration reaches the same."""
    from phmm_pyro.infer.env_posterior import newton_map
    from phmm_pyro.infer.map import env_map, score_env

    system, train, _ = fitted
    d = train.by_primitive(PRIMS[0])[4]
    phmm, seq, words = _case(system, d)
    low, high = np.array([0.5]), np.array([3.5])
    found = [env_map(phmm, seq, words, [np.nan], low, high, [s]) for s in
             (0.5, 2.0, 2.7, 3.5)]
    maps = np.array([m[0] for m, _ in found])
    assert np.ptp(maps) < 1e-3, maps
    fine = np.linspace(0.5, 3.5, 301)
    ll = score_env(phmm, seq, words, [np.nan], fine[:, None])
    assert found[0][1] >= ll.max() - 1e-6
    assert abs(maps[0] - fine[np.argmax(ll)]) < 0.01
    z, zll, _ = newton_map(phmm, seq, words, [np.nan], low, high)
    assert abs(z[0] - maps[0]) < 1e-3 and zll >= found[0][1] - 1e-6
    # without the grid seed, L-BFGS from one start is what it was: never worse than it
    m, llm = env_map(phmm, seq, words, [np.nan], low, high, [3.4], n_grid=0)
    assert llm >= score_env(phmm, seq, words, [np.nan], [[3.4]])[0] - 1e-9


def test_value_hessian_matches_autograd_gradients(fitted):
    """The Hessian from batched values equals differences of autograd's gradients."""
    from phmm_pyro.infer.env_posterior import value_hessian
    from phmm_pyro.infer.map import env_log_likelihood_and_grad

    system, train, _ = fitted
    d = train.by_primitive(PRIMS[1])[2]
    phmm, seq, words = _case(system, d)
    at = np.array([1.7])
    H = value_hessian(phmm, seq, words, [np.nan], at, np.array([3e-3]))
    f = env_log_likelihood_and_grad(phmm, seq, words, [np.nan])
    ref = (f(at + 1e-4)[1] - f(at - 1e-4)[1]) / 2e-4
    assert H[0, 0] == pytest.approx(ref[0], rel=1e-3, abs=1e-3)


def test_truncated_normal_matches_scipy():
    from scipy.stats import truncnorm

    from phmm_pyro.infer.env_posterior import truncated_normal

    for mu, sd in ((1.0, 0.3), (3.5, 0.2), (0.5, 5.0), (3.45, 0.01), (2.0, 1e-5)):
        d = truncnorm((0.5 - mu) / sd, (3.5 - mu) / sd, loc=mu, scale=sd)
        mean, lo, hi = truncated_normal(mu, sd, 0.5, 3.5, 0.9)
        assert mean == pytest.approx(d.mean(), abs=1e-9)
        assert [lo, hi] == pytest.approx(d.ppf([0.05, 0.95]), abs=1e-8)


def test_laplace_marginals_stay_in_the_box_without_nan():
    """A flat or convex likelihood (no curvature, a MAP on the edge): intervals inside the
    prior box, widening with the temperature, never NaN."""
    from phmm_pyro.infer.env_posterior import EnvLaplace, laplace_marginals

    low, high = np.array([0.5, 0.0]), np.array([3.5, 2.0])
    for H in (np.zeros((2, 2)), np.array([[5.0, 0.0], [0.0, -400.0]]),
              np.array([[-900.0, 100.0], [100.0, -50.0]])):
        lap = EnvLaplace(np.array([3.5, 1.0]), 0.0, H, low, high)
        widths = []
        for tau in (1.0, 30.0, 1000.0):
            rows = laplace_marginals(lap, tau)
            arr = np.array(rows)
            assert np.isfinite(arr).all()
            assert (arr[:, 1:] >= low[:, None] - 1e-12).all()
            assert (arr[:, 1:] <= high[:, None] + 1e-12).all()
            assert all(r[2] <= r[1] <= r[3] for r in rows)
            widths.append([r[3] - r[2] for r in rows])
        assert (np.diff(np.array(widths), axis=0) >= -1e-12).all()
    with pytest.raises(ValueError, match="temperature"):
        laplace_marginals(lap, 0.0)


def test_calibration_is_stored_and_round_trips(fitted):
    from phmm_pyro import MotionLanguageSystem

    system, _, path = fitted
    cal = system.env_posterior
    assert cal is not None and cal.features == ["box_size"] and cal.method == "laplace"
    assert list(cal.temperature) == ["box_size"]
    assert np.isfinite(cal.temperature["box_size"]) and cal.temperature["box_size"] > 0
    # 6 of each primitive's 9 demos scored; fewer demos than the 10 folds: one fold per demo
    assert cal.n_demos == 12 and cal.folds == 9
    back = MotionLanguageSystem.load(path)
    assert back.env_posterior == cal
    assert back.env_posterior.temperature == cal.temperature


def test_an_older_file_with_one_temperature_loads_it_for_every_feature(fitted, tmp_path):
    """Files written before per-feature calibration store one number: it loads as that
    temperature for every calibrated feature, and describe uses it."""
    from phmm_pyro import MotionLanguageSystem

    system, train, path = fitted
    tau = system.env_posterior.temperature["box_size"]

    def edit(meta):
        meta["env_posterior"]["temperature"] = 2.5 * tau

    old = MotionLanguageSystem.load(_rewrite_meta(path, tmp_path / "old.safetensors", edit))
    assert old.env_posterior.temperature == {"box_size": 2.5 * tau}
    d = train.by_primitive(PRIMS[0])[1]
    r = old.describe((d.t, d.pos), uncertainty=True)
    ref = system.describe((d.t, d.pos), uncertainty=True, temperature=2.5 * tau)
    assert r.env_posterior == ref.env_posterior
    assert r.env_posterior["_temperature"] == {"box_size": 2.5 * tau}


def _rewrite_meta(src, dst, edit):
    """A copy of a model file with its metadata edited (checksums recomputed: what passes
    the integrity checks and must be caught by the meaning checks)."""
    import hashlib

    from safetensors import safe_open
    from safetensors.numpy import save_file

    with safe_open(str(src), framework="numpy") as fh:
        header = dict(fh.metadata())
        arrays = {k: fh.get_tensor(k) for k in fh.keys()}
    meta = json.loads(header["meta"])
    edit(meta)
    header["meta"] = json.dumps(meta)
    header["meta_sha256"] = hashlib.sha256(header["meta"].encode()).hexdigest()
    save_file(arrays, str(dst), metadata=header)
    return dst


@pytest.mark.parametrize("value, match", [
    (-1.0, "temperature"), (float("nan"), "temperature"), ("hot", "temperature"),
    (0.0, "temperature"), ({"box_size": -2.0}, "temperature"),
    ({"box_size": True}, "temperature"), ({"mass": 3.0}, "features"),
    ({"box_size": 3.0, "mass": 3.0}, "features")])
def test_a_bad_stored_temperature_is_refused(fitted, tmp_path, value, match):
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.errors import ModelFileError

    _, _, path = fitted

    def edit(meta):
        meta["env_posterior"]["temperature"] = value

    bad = _rewrite_meta(path, tmp_path / "bad.safetensors", edit)
    with pytest.raises(ModelFileError, match=match):
        MotionLanguageSystem.load(bad)


def test_a_file_without_calibration_loads_and_describe_says_why(fitted, tmp_path):
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.errors import QueryError

    system, train, path = fitted
    old = _rewrite_meta(path, tmp_path / "old.safetensors",
                        lambda meta: meta.pop("env_posterior"))
    back = MotionLanguageSystem.load(old)
    assert back.env_posterior is None
    d = train.by_primitive(PRIMS[0])[0]
    with pytest.raises(QueryError, match="calibrated"):
        back.describe((d.t, d.pos), uncertainty=True)
    with pytest.raises(QueryError, match="unknown environment feature"):
        system.describe((d.t, d.pos), env={"box_size": 2.0}, uncertainty=True)


def test_describe_uncertainty_gives_map_mean_interval_and_method(fitted):
    from phmm_pyro.data import make_navigation_dataset

    system, _, _ = fitted
    d = make_navigation_dataset(seed=1, n_per_primitive=3, primitives=PRIMS[:1])[2]
    plain = system.describe((d.t, d.pos))
    r = system.describe((d.t, d.pos), uncertainty=True)
    assert plain.env_posterior is None
    post = r.env_posterior["box_size"]
    assert r.env_posterior["_method"] == "laplace"
    assert r.env_posterior["_temperature"] == system.env_posterior.temperature  # per feature
    lo, hi = system.env_ranges["box_size"]
    pad = 0.25 * (hi - lo)
    assert lo - pad <= post["low"] <= post["mean"] <= post["high"] <= hi + pad
    assert post["low"] <= post["map"] <= post["high"]
    assert post["map"] == pytest.approx(plain.env["box_size"], abs=1e-3)  # the same MAP
    assert r.env_interval["box_size"] == (post["mean"], post["low"], post["high"])
    # a larger temperature widens the interval around the same MAP
    wide = system.describe((d.t, d.pos), uncertainty=True,
                           temperature=4 * system.env_posterior.temperature["box_size"])
    w = wide.env_posterior["box_size"]
    assert w["high"] - w["low"] > post["high"] - post["low"]
    assert w["map"] == pytest.approx(post["map"], abs=1e-9)


def test_phmm_describe_prints_the_posterior(fitted, tmp_path, caplog):
    from omegaconf import OmegaConf

    from phmm_pyro.cli.describe import describe

    system, train, path = fitted
    d = train.by_primitive(PRIMS[1])[0]
    import pandas as pd

    traj = tmp_path / "one.csv"
    pd.DataFrame({"t": d.t, "x": d.pos[:, 0], "y": d.pos[:, 1]}).to_csv(traj, index=False)
    cfg = OmegaConf.create({"model_path": str(path), "trajectory": str(traj), "env": {},
                            "device": "cpu", "uncertainty": True})
    with caplog.at_level(logging.INFO, logger="phmm_pyro.cli.describe"):
        res = describe(cfg)
    text = caplog.text
    v = res.env_posterior["box_size"]
    tau = system.env_posterior.temperature["box_size"]
    assert "posterior:   laplace" in text and "temperature per feature" in text
    assert f"box_size: MAP {v['map']:.4g}, mean {v['mean']:.4g}, 90% interval " \
           f"[{v['low']:.4g}, {v['high']:.4g}], temperature {tau:.3g}" in text
    caplog.clear()
    cfg.uncertainty = False
    with caplog.at_level(logging.INFO, logger="phmm_pyro.cli.describe"):
        assert describe(cfg).env_posterior is None
    assert "posterior:" not in caplog.text


def test_calibration_refits_on_folds_without_touching_the_model(fitted):
    """The fold refits work on copies: the system's dependency and samples are unchanged,
    and a fold's dependency differs from the full fit's (it saw fewer demos)."""
    from phmm_pyro.system.uncertainty import fold_phmms

    system, _, _ = fitted
    lib = system.library
    p = lib.phmms[PRIMS[0]]
    before = p.parameters(p.theta_[:3]).params.means.clone()
    keep = {n: np.arange(0, len(q.f_), 2) for n, q in lib.phmms.items()}
    refit = fold_phmms(lib.phmms, keep, lib.sharing, lib.holdout)
    assert refit[PRIMS[0]].dependency is not p.dependency
    assert len(refit[PRIMS[0]].f_) == len(keep[PRIMS[0]]) < len(p.f_)
    assert torch.equal(p.parameters(p.theta_[:3]).params.means, before)
    other = refit[PRIMS[0]].parameters(p.theta_[:3]).params.means
    assert not torch.allclose(other, before)


def test_held_out_demos_are_spread_over_the_folds_and_capped(fitted):
    """Every demo up to max_per_primitive is scored once, taken from the folds in turn; a
    primitive with fewer demos than folds gets one fold per demo."""
    from phmm_pyro.system.uncertainty import held_out_pieces

    system, train, _ = fitted
    boxes = sorted(d.env["box_size"] for d in train)
    pieces, truths, k = held_out_pieces(system, train, folds=10, max_per_primitive=25)
    assert k == 9 and len(pieces) == len(train) == 18
    assert sorted(truths[:, 0]) == boxes  # each demo once
    pieces, truths, k = held_out_pieces(system, train, folds=3, max_per_primitive=4)
    assert k == 3 and len(pieces) == 8
    assert all(np.isfinite(p.map).all() for p in pieces)


@pytest.mark.slow
def test_coverage_on_held_out_demos_of_another_seed(fitted):
    """The calibrated 90 % intervals on demos of another seed (never used in fitting or
    calibration) cover the true box size on most of them."""
    from phmm_pyro.data import make_navigation_dataset

    system, _, _ = fitted
    test = make_navigation_dataset(seed=1, n_per_primitive=9, primitives=PRIMS)
    hits = []
    for d in test:
        v = system.describe((d.t, d.pos), uncertainty=True).env_posterior["box_size"]
        hits.append(v["low"] <= d.env["box_size"] <= v["high"])
    assert 0.7 <= np.mean(hits) <= 1.0, np.mean(hits)


def test_phmm_train_env_calibration_switch():
    """``env_calibration``: on by default in phmm-train's config, false skips, a mapping
    passes its settings, anything else is one ConfigError."""
    from omegaconf import OmegaConf

    from phmm_pyro.cli.common import CONFIG_DIR
    from phmm_pyro.cli.train import _env_calibration
    from phmm_pyro.errors import ConfigError

    assert OmegaConf.load(f"{CONFIG_DIR}/train.yaml").env_calibration is True
    assert _env_calibration(OmegaConf.create({})) is True
    assert _env_calibration(OmegaConf.create({"env_calibration": False})) is False
    assert _env_calibration(OmegaConf.create({"env_calibration": {"folds": 4}})) == {"folds": 4}
    for bad in ({"fold": 4}, "yes"):
        with pytest.raises(ConfigError, match="env_calibration"):
            _env_calibration(OmegaConf.create({"env_calibration": bad}))
