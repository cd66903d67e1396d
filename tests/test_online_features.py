"""Online recognition of every ``features`` option, planar and 3-D (issues 20, 21): the
recognizer on the offline model exactly (the offline score and
``distribution().filter`` to 1e-8), the position channels in 3-D against a written-out
Gaussian, the remainder in 3-D and as positions, the command on a 3-D model."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import pytest

from phmm_pyro import MotionLanguageSystem
from phmm_pyro.data import DemonstrationFormatError, make_navigation_dataset
from phmm_pyro.invariants import InvariantEncoder, PositionEncoder
from phmm_pyro.online import OnlineRecognizer, PositionModel, RecognizerConfig
from phmm_pyro.scenarios.reach3d import make_reach_dataset

PRIMS = ("go straight", "turn left", "turn right")
# (data, features): the encoder as conf/features/*.yaml builds it
CASES = {
    ("reach3d", "direction3d"): lambda: InvariantEncoder(features="heading", smoothing=0.25,
                                                         moving_fraction=0.05),
    ("reach3d", "position"): PositionEncoder,
    ("navigation", "curvature"): lambda: InvariantEncoder(features="curvature"),
    ("navigation", "angular_rate"): lambda: InvariantEncoder(features="angular_rate"),
    ("navigation", "position"): PositionEncoder,
}


def _data(data, seed, n):
    if data == "reach3d":
        return make_reach_dataset(seed=seed, n_per_primitive=n)
    return make_navigation_dataset(seed=seed, n_per_primitive=n, primitives=PRIMS)


_SYSTEMS = {}


def _system(case):
    if case not in _SYSTEMS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _SYSTEMS[case] = MotionLanguageSystem.fit(
                _data(case[0], 0, 6), features=CASES[case](), n_states=5,
                thmm_kwargs={"max_iter": 15})
    return _SYSTEMS[case]


def _stream(rec, d):
    """Stream demo ``d``; the last estimate and the causal features (T, F)."""
    rec.reset()
    feats = []
    for k in range(len(d.t)):
        e = rec.update(d.t[k], *d.pos[k])
        feats.append(rec.encoder.values.copy())
    return e, np.array(feats)


def _exact_stream(case):
    """A held-out demo streamed with the duration known, no feature noise and no extra
    channels (the offline model); the recognizer, the causal features (T, F), T."""
    system = _system(case)
    d = _data(case[0], 7, 1)[1]
    T = d.t[-1] - d.t[0]
    rec = OnlineRecognizer(system, env=dict(d.env), config=RecognizerConfig(
        durations=(T,), feature_noise=0.0, duration_aware=False, position=False))
    assert rec.dim == d.pos.shape[1]
    rec.reset()
    feats, posts = [], {}
    for k in range(len(d.t)):
        e = rec.update(d.t[k], *d.pos[k])
        feats.append(rec.encoder.values.copy())
        if k in (8, len(d.t) // 2):
            posts[k] = {p: rec.state_posterior(p)[0] for p in rec.primitives}
    return system, d, T, rec, e, np.array(feats), posts


def _textbook_log_likelihood(params, tau, feats):
    """log p(o_1..T) of a left-to-right tHMM with end state written out: torch's
    MultivariateNormal emissions and the log-space forward over the full transition
    matrix (scipy's logsumexp), then the last state's exit."""
    import torch
    from scipy.special import logsumexp as lse

    x = torch.as_tensor(np.column_stack([tau, feats]))
    comp = torch.distributions.MultivariateNormal(params.means, params.covs).log_prob(
        x[:, None, None, :]) + torch.log(params.weights)  # (T, N, K)
    lb = torch.logsumexp(comp, -1).numpy()
    A = params.trans.numpy()
    logA = np.where(A > 0, np.log(np.where(A > 0, A, 1.0)), -np.inf)
    la = np.full(A.shape[0], -np.inf)
    la[0] = lb[0, 0]
    for k in range(1, len(lb)):
        la = lse(la[:, None] + logA, axis=0) + lb[k]
    return float(la[-1] + np.log1p(-A[-1, -1]))


@pytest.mark.parametrize("case", list(CASES), ids=lambda c: f"{c[0]}-{c[1]}")
def test_online_equals_offline_filter_and_textbook_likelihood(case):
    """The filtered state equals ``distribution().filter`` on the prefixes checked, and the
    ended likelihood the textbook forward recursion of the same tHMM (an independent
    reference: torch's Gaussian, scipy's logsumexp), to 1e-8."""
    import torch

    system, d, T, rec, e, feats, posts = _exact_stream(case)
    assert np.isfinite(feats).all() and feats.shape[1] == len(system.library.encoder.kinds(
        rec.dim))
    assert len(posts) == 2
    for k, got in posts.items():
        tau = (d.t[: k + 1] - d.t[0]) / T
        value = torch.as_tensor(np.column_stack([tau, feats[: k + 1]]))
        for p in rec.primitives:
            want = system.library.phmms[p].thmm.distribution().filter(value).probs
            assert np.allclose(got[p], want.numpy(), rtol=1e-8, atol=1e-12), (p, k)
    tau = (d.t - d.t[0]) / T
    for p in rec.primitives:
        ref = _textbook_log_likelihood(system.library.phmms[p].lambda_bar, tau, feats)
        assert math.isclose(e.log_likelihood_ended[p], ref, rel_tol=1e-8), p


@pytest.mark.parametrize("case", list(CASES), ids=lambda c: f"{c[0]}-{c[1]}")
def test_online_equals_offline_score(case):
    """The ended likelihood equals ``TimeBasedHMM.score`` of the causal features, to 1e-8
    (on curvature too, whose spikes spread one sample's emissions over thousands of nats:
    tests/test_underflow.py)."""
    system, d, T, rec, e, feats, _ = _exact_stream(case)
    seq = np.column_stack([d.t, feats])
    for p in rec.primitives:
        offline = system.library.phmms[p].thmm.score(seq)
        assert math.isclose(e.log_likelihood_ended[p], offline, rel_tol=1e-8), p


@pytest.mark.parametrize("case", list(CASES), ids=lambda c: f"{c[0]}-{c[1]}")
def test_default_recognizer_on_held_out_demos(case):
    """The default recognizer (position channels on, in the model's dimension): finite
    posteriors summing to one and the held-out demos recognised at their end."""
    system = _system(case)
    test = _data(case[0], 11, 1)
    hits = 0
    for d in test:
        rec = OnlineRecognizer(system, env=dict(d.env), sentence=d.sentence)
        assert rec.position_model is not None and rec.position_model.D == d.pos.shape[1]
        e, _ = _stream(rec, d)
        p = np.array(list(e.probabilities.values()))
        assert np.isfinite(p).all() and math.isclose(p.sum(), 1.0, rel_tol=1e-12)
        assert 0.0 <= e.phase <= 1.0 and np.isfinite(e.duration)
        hits += e.best == d.primitive
    assert hits >= len(test) - 1, f"{hits} of {len(test)}"


@pytest.mark.parametrize("case", [("reach3d", "direction3d"), ("reach3d", "position"),
                                  ("navigation", "position")], ids=lambda c: f"{c[0]}-{c[1]}")
def test_remainder_continues_from_the_current_pose(case):
    """Mid-motion, the predicted rest starts where the motion is (the encoder's smoothed
    pose for the invariants, the sample itself for positions), in the model's dimension,
    finite, and ends nearer the demo's end than the motion is now."""
    system = _system(case)
    d = _data(case[0], 7, 1)[0]
    rec = OnlineRecognizer(system, env=dict(d.env), sentence=d.sentence)
    K = len(d.t) // 3
    for k in range(K):
        rec.update(d.t[k], *d.pos[k])
    r = rec.predict_remainder()
    cols = ["x", "y", "z"][:d.pos.shape[1]]
    xyz = r[cols].to_numpy()
    assert len(r) >= 2 and np.isfinite(r.to_numpy(dtype=float)).all()
    start = rec.encoder.values if case[1] == "position" else rec.encoder.position
    np.testing.assert_allclose(xyz[0], start, rtol=0, atol=1e-12)
    assert r.t.iloc[0] == d.t[K - 1]
    assert np.linalg.norm(xyz[-1] - d.pos[-1]) < np.linalg.norm(d.pos[K - 1] - d.pos[-1])
    if case == ("reach3d", "direction3d"):
        assert {"speed", "heading", "elevation"} <= set(r.columns)


@pytest.mark.parametrize("D", [2, 3])
def test_position_model_is_the_gaussian_written_out(D):
    """At grid phases the position channel is log N(disp; mean_g, cov_g) (scipy), in 2-D
    and 3-D; between grid points the mean is interpolated linearly."""
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(D)
    P, G = 3, 11
    mean = rng.normal(size=(P, G, D))
    A = rng.normal(size=(P, G, D, D))
    cov = A @ np.swapaxes(A, -1, -2) + 0.5 * np.eye(D)
    pm = PositionModel(mean, cov, mean[:, 0], cov[:, 0])
    tau = np.array([0.0, 0.3, 0.7, 1.0, 1.4])  # grid points (1.4: held at the end)
    disp = rng.normal(size=D)
    got = pm.log_prob(tau, *disp)
    for p in range(P):
        for j, tj in enumerate(tau):
            g = int(round(min(tj, 1.0) * (G - 1)))
            want = multivariate_normal(mean[p, g], cov[p, g]).logpdf(disp)
            assert got[p, j] == pytest.approx(want, rel=1e-10)
    half = pm.log_prob(np.array([0.05]), *disp)  # halfway between grid 0 and 1
    for p in range(P):
        g = int(round(0.05 * (G - 1)))  # the covariance of the nearest grid point
        m = 0.5 * (mean[p, 0] + mean[p, 1])
        assert half[p, 0] == pytest.approx(multivariate_normal(m, cov[p, g]).logpdf(disp),
                                           rel=1e-10)
    start = pm.start_log_prob(*disp)
    for p in range(P):
        assert start[p] == pytest.approx(multivariate_normal(mean[p, 0], cov[p, 0]).logpdf(
            disp), rel=1e-10)
    with pytest.raises(ValueError, match="displacement coordinates"):
        pm.log_prob(tau, *disp[:1])


def test_3d_model_needs_z():
    rec = OnlineRecognizer(_system(("reach3d", "position")), env={"height": 0.2})
    with pytest.raises(DemonstrationFormatError, match="no z") as err:
        rec.update(0.0, 0.1, 0.2)
    assert err.value.problem == "missing_columns"
    rec.update(0.0, 0.1, 0.2, 0.0)  # then it takes the sample
    assert rec.estimate is not None


def test_recognize_command_on_a_3d_model(tmp_path):
    """``phmm-recognize`` on a 3-D model (it stopped with 'too many values to unpack')."""
    from omegaconf import OmegaConf

    from phmm_pyro.cli.recognize import recognize

    system = _system(("reach3d", "direction3d"))
    model = tmp_path / "model.safetensors"
    system.save(model)
    d = _data("reach3d", 7, 1)[2]
    traj = tmp_path / "traj.csv"
    pd.DataFrame({"t": d.t, "x": d.pos[:, 0], "y": d.pos[:, 1], "z": d.pos[:, 2]}).to_csv(
        traj, index=False)
    out = tmp_path / "rec.csv"
    cfg = OmegaConf.create({"model_path": str(model), "trajectory": str(traj), "demo_id": None,
                            "env": dict(d.env), "sentence": d.sentence, "out": str(out),
                            "rule": {"threshold": 0.005, "hold": 0.1,
                                     "correlation_time": 0.4}})
    table = recognize(cfg)
    back = pd.read_csv(out)
    assert len(back) == len(d.t) and back.best.iloc[-1] == d.primitive == table.best.iloc[-1]
    probs = back[[c for c in back.columns if c.startswith("p[")]].to_numpy()
    assert np.isfinite(probs).all() and np.allclose(probs.sum(1), 1.0)
    pd.DataFrame({"t": d.t, "x": d.pos[:, 0], "y": d.pos[:, 1]}).to_csv(traj, index=False)
    from phmm_pyro.cli.common import UserError

    with pytest.raises(UserError, match="missing column"):
        recognize(cfg)
