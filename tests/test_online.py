"""Online recognition: exactness against the offline score, causality, errors, the rule."""

from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from phmm_pyro import MotionLanguageSystem
from phmm_pyro.data import DemonstrationFormatError, make_navigation_dataset
from phmm_pyro.online import (
    DisagreementRule,
    OnlineInvariantEncoder,
    OnlineRecognizer,
    PositionModel,
    RecognizerConfig,
    recognize_trajectory,
)

ROOT = Path(__file__).resolve().parents[1]
PRIMS = ("go straight", "turn left", "turn right")


def _fit(time_axis, **kwargs):
    ds = make_navigation_dataset(seed=0, n_per_primitive=6, primitives=PRIMS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return MotionLanguageSystem.fit(ds, n_states=5, time_axis=time_axis,
                                        thmm_kwargs={"max_iter": 15}, **kwargs)


@pytest.fixture(scope="module")
def phase_system():
    return _fit("phase")


@pytest.fixture(scope="module")
def absolute_system():
    return _fit("absolute")


@pytest.fixture(scope="module")
def held_out():
    return make_navigation_dataset(seed=7, n_per_primitive=3, primitives=PRIMS)


def _recognizer(system, env=None, sentence=None, **options):
    return OnlineRecognizer(system, env=env, sentence=sentence,
                            config=RecognizerConfig.from_options(options))


def _stream(rec, d):
    rec.reset()
    feats = []
    for k in range(len(d.t)):
        e = rec.update(d.t[k], d.xy[k, 0], d.xy[k, 1])
        feats.append((rec.encoder.speed, rec.encoder.feature))
    return e, np.column_stack([d.t, np.array(feats)])


def test_last_sample_equals_offline_score_absolute(absolute_system, held_out):
    # feature_noise=0: the same model as offline (the default adds the causal features'
    # estimation noise to every state's covariance).
    rec = _recognizer(absolute_system, env={"box_size": 2.0}, feature_noise=0.0)
    for d in held_out[::3]:
        e, seq = _stream(rec, d)
        for p in rec.primitives:
            offline = absolute_system.library.phmms[p].thmm.score(seq)
            assert math.isclose(e.log_likelihood_ended[p], offline, rel_tol=1e-8), p


@pytest.mark.parametrize("jacobian", [False, True])
def test_last_sample_equals_offline_score_phase_known_duration(phase_system, held_out,
                                                               jacobian):
    # With the duration known (one hypothesis), tau = t / T is the offline phase axis. With
    # the Jacobian the online likelihood is a density of t, the offline one of tau: they
    # differ by n log T, exactly.
    for d in held_out[::3]:
        T = d.t[-1] - d.t[0]
        rec = _recognizer(phase_system, env={"box_size": 2.0}, durations=[T],
                               feature_noise=0.0, jacobian=jacobian, duration_aware=False,
                               position=False)
        e, seq = _stream(rec, d)
        for p in rec.primitives:
            offline = phase_system.library.phmms[p].thmm.score(seq)
            if jacobian:
                offline -= len(d.t) * math.log(T)
            assert math.isclose(e.log_likelihood_ended[p], offline, rel_tol=1e-8), p


@pytest.mark.parametrize("time_axis", ["absolute", "phase"])
def test_state_posterior_equals_distribution_filter(absolute_system, phase_system, held_out,
                                                    time_axis):
    """The online filtered state equals ``TimeBasedHMM.distribution().filter`` on the
    prefix (Pyro's DiscreteHMM.filter), at several prefix lengths, for every primitive."""
    import torch

    system = absolute_system if time_axis == "absolute" else phase_system
    d = held_out[2]
    T = d.t[-1] - d.t[0]
    rec = _recognizer(system, env={"box_size": 2.0}, feature_noise=0.0,
                           durations=[T] if time_axis == "phase" else 32,
                           duration_aware=False)
    feats = []
    for k in range(len(d.t)):
        rec.update(d.t[k], *d.xy[k])
        feats.append((rec.encoder.speed, rec.encoder.feature))
        if k in (10, len(d.t) // 2, len(d.t) - 1):
            tau = d.t[: k + 1] - d.t[0]
            if time_axis == "phase":
                tau = tau / T
            value = torch.as_tensor(np.column_stack([tau, np.array(feats)]))
            for p in rec.primitives:
                want = system.library.phmms[p].thmm.distribution().filter(value).probs
                got = rec.state_posterior(p)[0]
                assert np.allclose(got, want.numpy(), rtol=1e-8, atol=1e-12), (p, k)


def test_duration_aware_speed_scales_with_one_over_duration(phase_system):
    """Shorter duration hypotheses expect faster motion: at each primitive's fastest state
    the speed shift falls with T (the grid is increasing)."""
    rec = _recognizer(phase_system, env={"box_size": 2.0}, durations=12)
    shift = rec.speed_shift_[..., 0]  # (P, J, N)
    for i, p in enumerate(rec.primitives):
        peak = int(np.argmax(phase_system.library.phmms[p].thmm.params_.means[:, 0, 1].numpy()))
        assert (np.diff(shift[i, :, peak]) < 0).all(), p


def test_prefix_likelihood_marginalises_duration(phase_system, held_out):
    """The prefix log-likelihood is log sum_j p(T_j) p(prefix | T_j): check it against one
    single-hypothesis recognizer per T_j (independent runs)."""
    d = held_out[1]
    k = len(d.t) // 2
    rec = _recognizer(phase_system, env={"box_size": 2.0}, durations=5)
    for i in range(k):
        e = rec.update(d.t[i], *d.xy[i])
    grid = rec.durations_
    singles = []
    for T in grid:
        r1 = _recognizer(phase_system, env={"box_size": 2.0}, durations=[T])
        for i in range(k):
            e1 = r1.update(d.t[i], *d.xy[i])
        singles.append([e1.log_likelihood[p] for p in rec.primitives])
    singles = np.array(singles)  # (J, P)
    for j, p in enumerate(rec.primitives):
        want = np.logaddexp.reduce(rec.log_duration_prior_[j] + singles[:, j])
        assert math.isclose(e.log_likelihood[p], want, rel_tol=1e-10)


def test_feature_noise_inflates_the_covariances(absolute_system, held_out):
    """With noise n added to the feature variances, the last-sample likelihood is the
    offline score of a model whose covariances are inflated by n^2 (an independent path:
    the offline estimator on modified parameters)."""
    import copy

    import torch

    d = held_out[4]
    noise = (0.03, 0.05)
    rec = _recognizer(absolute_system, env={"box_size": 2.0}, feature_noise=noise)
    e, seq = _stream(rec, d)
    for p in rec.primitives:
        thmm = copy.deepcopy(absolute_system.library.phmms[p].thmm)
        covs = thmm.params_.covs.clone()
        covs[..., 1, 1] += noise[0] ** 2
        covs[..., 2, 2] += noise[1] ** 2
        thmm.params_ = thmm.params_._replace(covs=covs.to(torch.float64))
        assert math.isclose(e.log_likelihood_ended[p], thmm.score(seq), rel_tol=1e-8), p
    with pytest.raises(ValueError, match="feature_noise"):
        _recognizer(absolute_system, env={"box_size": 2.0}, feature_noise=(0.1,))


def test_recognizes_held_out_and_phase_grows(phase_system, held_out):
    rec = _recognizer(phase_system, env={"box_size": 2.0})
    for d in held_out:
        rec.reset()
        phases = []
        for k in range(len(d.t)):
            e = rec.update(d.t[k], *d.xy[k])
            assert math.isclose(sum(e.probabilities.values()), 1.0, rel_tol=1e-12)
            assert 0.0 <= e.phase <= 1.0
            phases.append(e.phase)
        assert e.best == d.primitive, d.demo_id
        assert phases[-1] > 0.85
        assert abs(e.duration - d.t[-1]) < 0.25 * d.t[-1]
        assert abs(phases[len(phases) // 2] - 0.5) < 0.2


def test_encoder_is_causal_and_exact_on_a_line():
    # Constant speed along a 30 degree line: speed and zero relative heading, and the
    # features at sample k do not depend on what comes after it.
    t = np.arange(200) / 50.0
    v, ang = 0.4, math.radians(30)
    xy = np.column_stack([v * t * math.cos(ang), v * t * math.sin(ang)])
    enc = OnlineInvariantEncoder(window=0.2)
    out = np.array([enc.update(tk, *p) for tk, p in zip(t, xy, strict=True)])
    assert np.allclose(out[5:, 0], v, rtol=1e-9)
    assert np.allclose(out[:, 1], 0.0, atol=1e-9)
    assert math.isclose(enc.reference, ang, rel_tol=1e-9)
    bent = xy.copy()
    bent[120:, 0] += 0.5 * (t[120:] - t[120]) ** 2
    enc2 = OnlineInvariantEncoder(window=0.2)
    out2 = np.array([enc2.update(tk, *p) for tk, p in zip(t, bent, strict=True)])
    assert np.array_equal(out2[:120], out[:120])
    assert not np.allclose(out2[125:, 1], 0.0)


def test_encoder_memory_is_bounded():
    enc = OnlineInvariantEncoder(window=10.0, max_samples=16)
    for k in range(500):
        enc.update(k * 0.001, 0.001 * k, 0.0)
    assert enc._hi - enc._lo == 16 and enc._a.shape[0] == 32  # a ring of 2 x 16 rows


@pytest.mark.parametrize("sample, problem", [
    ((0.1, float("nan"), 0.0), "bad_value"),
    ((0.1, 0.0, float("inf")), "bad_value"),
    ((float("nan"), 0.0, 0.0), "bad_value"),
    ((0.1, "a", 0.0), "bad_value"),
    ((0.02, 0.0, 0.0), "time_not_increasing"),
    ((0.04, 0.0, 0.0), "time_not_increasing"),
])
def test_bad_samples_raise_one_clear_error(absolute_system, sample, problem):
    rec = _recognizer(absolute_system, env={"box_size": 1.0})
    rec.update(0.0, 0.0, 0.0)
    before = rec.update(0.04, 0.0, 0.01)
    with pytest.raises(DemonstrationFormatError) as err:
        rec.update(*sample)
    assert err.value.problem == problem
    assert "online stream" in str(err.value) and "sample 2" in str(err.value)
    # The bad sample was not taken: the next good one continues the motion.
    after = rec.update(0.06, 0.0, 0.015)
    assert after.t > before.t


def test_z_is_validated(absolute_system):
    rec = _recognizer(absolute_system, env={"box_size": 1.0})
    with pytest.raises(DemonstrationFormatError, match="z is nan"):
        rec.update(0.0, 0.0, 0.0, float("nan"))
    rec.update(0.0, 0.0, 0.0, 1.0)


def test_env_is_validated_like_generate(absolute_system):
    with pytest.raises(ValueError, match="missing environment"):
        _recognizer(absolute_system, env={})
    with pytest.raises(ValueError, match="unknown environment"):
        _recognizer(absolute_system, env={"box_size": 1.0, "colour": 2.0})


def test_rule_series_matches_streaming_flag():
    rule = DisagreementRule(threshold=0.1, hold=0.14)
    t = np.arange(20) * 0.05
    p = np.array([0.5] * 4 + [0.05] * 2 + [0.5] + [0.05] * 5 + [0.5] * 8)
    # Below from t=0.35 (index 7) on: fires at index 10 (0.15 s later, >= hold).
    assert rule.first_alarm(t, p) == pytest.approx(t[10])
    assert DisagreementRule(threshold=0.1, hold=1.0).first_alarm(t, p) is None
    with pytest.raises(ValueError):
        DisagreementRule(threshold=1.5)


def test_disagreement_flags_the_wrong_sentence_only(phase_system, held_out):
    d = next(x for x in held_out if x.primitive == "turn left")
    rule = DisagreementRule()
    wrong = _recognizer(phase_system, env={"box_size": 2.0}, sentence="turn right",
                             rule=rule)
    right = _recognizer(phase_system, env={"box_size": 2.0}, sentence="turn left",
                             rule=rule)
    assert wrong.named == "turn right"
    flags_w = recognize_trajectory(wrong, d.t, d.xy)
    flags_r = recognize_trajectory(right, d.t, d.xy)
    assert flags_w.disagreement.iloc[-1] and not flags_r.disagreement.any()
    first = flags_w.t[flags_w.disagreement].iloc[0]
    series = flags_w["named_tempered"].to_numpy()
    assert first == pytest.approx(rule.first_alarm(flags_w.t.to_numpy(), series))
    # The tempered series is the rule's softmax of the streamed log-likelihoods.
    wrong.reset()
    for k in range(len(d.t)):
        e = wrong.update(d.t[k], *d.xy[k])
    ll = np.array([e.rule_log_likelihood[p] for p in wrong.primitives])
    assert e.named_probability == pytest.approx(
        rule.tempered(ll, phase_system.library.phmms["turn right"].thmm.dt_)[
            wrong.primitives.index("turn right")], rel=1e-12)
    assert first < d.t[-1]


def test_predict_remainder_continues_from_the_current_pose(phase_system, held_out):
    d = next(x for x in held_out if x.primitive == "turn right")
    rec = _recognizer(phase_system, env={"box_size": 2.0})
    k = len(d.t) // 2
    for i in range(k + 1):
        rec.update(d.t[i], *d.xy[i])
    rest = rec.predict_remainder()
    assert list(rest.columns) == ["t", "x", "y", "speed", "heading"]
    assert rest.t.iloc[0] == d.t[k]
    assert np.allclose(rest[["x", "y"]].iloc[0], rec.encoder.position)
    assert np.all(np.diff(rest.t) > 0)
    length = np.linalg.norm(np.diff(d.xy, axis=0), axis=1).sum()
    end_err = np.linalg.norm(rest[["x", "y"]].to_numpy()[-1] - d.xy[-1])
    assert end_err < 0.25 * length
    # Before any sample there is nothing to continue.
    rec.reset()
    with pytest.raises(RuntimeError):
        rec.predict_remainder()


def test_recognize_script(tmp_path, phase_system, held_out):
    model = tmp_path / "model.safetensors"
    phase_system.save(model)
    d = held_out[0]
    traj = tmp_path / "traj.csv"
    pd.DataFrame({"t": d.t, "x": d.xy[:, 0], "y": d.xy[:, 1]}).to_csv(traj, index=False)
    from omegaconf import OmegaConf

    from phmm_pyro.cli.recognize import recognize

    out = tmp_path / "rec.csv"
    cfg = OmegaConf.create({"model_path": str(model), "trajectory": str(traj), "demo_id": None,
                            "env": {"box_size": 2.0}, "sentence": "turn left",
                            "out": str(out), "plot": str(tmp_path / "rec.png"),
                            "rule": {"threshold": 0.005, "hold": 0.1, "correlation_time": 0.4}})
    table = recognize(cfg)
    back = pd.read_csv(out)
    assert len(back) == len(d.t)
    assert {"t", "best", "phase", "disagreement", "p[go straight]"} <= set(back.columns)
    assert back.best.iloc[-1] == d.primitive == table.best.iloc[-1]
    assert (tmp_path / "rec.png").stat().st_size > 0


def test_benchmark_runs_with_tiny_settings(tmp_path, phase_system, monkeypatch):
    model = tmp_path / "model.safetensors"
    phase_system.save(model)
    out = tmp_path / "online.csv"
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    monkeypatch.setattr(sys, "argv", ["online.py", f"out={out}", f"model_path={model}",
                                      "n_per_primitive=1", "durations=8"])
    import online as bench

    bench.main()
    table = pd.read_csv(out)
    acc = table[table.metric == "accuracy"]
    assert set(acc.method) == {"online", "rescore", "nearest"}
    assert len(acc) == 30 and acc.value.between(0, 1).all()
    for m in ("latency_median_ms", "cpu_latency_mean_ms", "false_alarm_rate",
              "said_remainder_err_pct", "disagree_early_before_60pct"):
        assert m in set(table.metric), m


@pytest.mark.parametrize("parametrisation", ["relative", "effects"])
def test_duration_aware_states_in_every_parametrisation(parametrisation, held_out):
    """The duration-aware speed means come from the PHMM's samples of f in whatever
    parametrisation they are expressed (``model=generalized`` uses ``effects``; the
    recognizer once assumed the state layout and failed on it)."""
    system = _fit("phase", phmm_kwargs={"parametrisation": parametrisation})
    rec = _recognizer(system, env={"box_size": 2.0})
    state = _fit("phase")
    ref = _recognizer(state, env={"box_size": 2.0})
    d = held_out[0]
    est, _ = _stream(rec, d)
    assert est.best == d.primitive == _stream(ref, d)[0].best
    assert np.isfinite(rec.speed_shift_).all() and np.abs(rec.speed_shift_).max() > 0


# The position channel -----------------------------------------------------------------------


class _Stub:
    """Just what PositionModel.from_system reads: env names and stored demo paths."""

    def __init__(self, env_names, demos):
        self.library = type("L", (), {"env_names": tuple(env_names)})()
        self.demos = demos
        self.demo_stats = {}

    def demo_paths(self, primitive, model_units=False):
        return list(self.demos.get(primitive) or [])

    def demo_statistics(self, primitive, model_units=False):
        return dict(self.demo_stats.get(primitive) or {})


def test_position_model_is_the_regression_on_the_environment():
    """Displacements exactly linear in the environment: the mean at a new environment is
    that line (an interpolation no demo was at), the residual covariance is only the
    floor, and log_prob is the bivariate normal density (closed form)."""
    rng = np.random.default_rng(0)

    def path(box, k):  # a slant of 0.1 m per unit of box, any sample count (linear in
        uu = np.linspace(0.0, 1.0, k)  # the index: resampling it onto the grid is exact)
        return np.column_stack([0.1 * box * uu, 2.0 * uu]) + [0.3, -1.0]

    boxes = rng.uniform(1.0, 3.0, 9)
    demos = {"a": [(np.array([b]), path(b, 40 + i)) for i, b in enumerate(boxes)],
             "b": [(np.array([b]), path(b, 40)[:, ::-1]) for b in boxes]}
    pm = PositionModel.from_system(_Stub(["box_size"], demos), ("a", "b"), {"box_size": 1.7},
                                   floor=0.01, n_grid=41, ridge=1e-9)
    want = path(1.7, 41) - path(1.7, 41)[0]
    assert np.allclose(pm.mean[0], want, atol=1e-5)
    length = np.mean([np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()
                      for p in demos for _, xy in demos[p]])
    assert np.allclose(pm.cov[0], (0.01 * length) ** 2 * np.eye(2), atol=1e-8)
    # Density at a grid phase: the closed-form bivariate normal.
    tau = np.array([0.25, 1.4])  # beyond 1: the end of the motion
    dx, dy = 0.05, 0.4
    lp = pm.log_prob(tau, dx, dy)
    for j, g in enumerate((10, 40)):
        S = pm.cov[0, g]
        r = np.array([dx, dy]) - pm.mean[0, g]
        ref = -0.5 * r @ np.linalg.solve(S, r) - 0.5 * np.log(np.linalg.det(S)) - np.log(
            2 * np.pi)
        assert lp[0, j] == pytest.approx(ref, rel=1e-10)


def test_position_model_needs_demos_of_every_primitive():
    demos = {"a": [(np.array([1.0]), np.zeros((5, 2)) + np.arange(5)[:, None])]}
    assert PositionModel.from_system(_Stub(["box_size"], demos), ("a", "b"),
                                     {"box_size": 1.0}) is None
    with pytest.raises(ValueError, match="singular"):
        PositionModel(np.zeros((1, 3, 2)), np.zeros((1, 3, 2, 2)))


def test_position_channel_is_constant_over_states(phase_system, held_out):
    """The channel is a term per (primitive, duration hypothesis): with one hypothesis the
    filtered states are those of the tHMMs alone, and the rule's log-likelihood at weight 0
    is the likelihood without the channel."""
    d = held_out[4]
    T = d.t[-1] - d.t[0]
    on = _recognizer(phase_system, env={"box_size": 2.0}, durations=[T],
                          rule=DisagreementRule(position_weight=0.0))
    off = _recognizer(phase_system, env={"box_size": 2.0}, durations=[T], position=False)
    assert on.position and not off.position
    for k in range(len(d.t) // 2):
        e_on = on.update(d.t[k], *d.xy[k])
        e_off = off.update(d.t[k], *d.xy[k])
    for p in on.primitives:
        assert np.allclose(on.state_posterior(p), off.state_posterior(p), rtol=1e-10)
        assert e_on.rule_log_likelihood[p] == pytest.approx(e_off.log_likelihood[p], rel=1e-12)
        assert e_on.log_likelihood[p] != pytest.approx(e_off.log_likelihood[p], rel=1e-6)


def test_position_channel_separates_what_the_features_cannot(phase_system, held_out):
    """A turn performed to its end is far, in position, from where a straight motion would
    be: the channel alone (tHMM features made uninformative by a huge feature noise)
    recognises every held-out demo at its last sample."""
    rec = _recognizer(phase_system, env={"box_size": 2.0}, feature_noise=(1e3, 1e3))
    for d in held_out:
        e, _ = _stream(rec, d)
        assert e.best == d.primitive, d.demo_id
    with pytest.raises(ValueError, match="position_weight"):
        _recognizer(phase_system, env={"box_size": 2.0}, position_weight=0.0)
    with pytest.raises(ValueError, match="position_weight"):
        DisagreementRule(position_weight=-1.0)


def test_duration_aware_emissions_equal_the_gaussian_density(phase_system):
    """The bank's emissions (the states' Gaussian weights on the sample's quadratic
    features) against the Gaussian log-density of each (p, j, n, k) written out with
    torch's MultivariateNormal: tau = t / T_j, the speed mean shifted by the hypothesis."""
    import torch

    rec = _recognizer(phase_system, env={"box_size": 2.0}, durations=6)
    par = rec.parameters  # the covariances the recognizer filters with (noise included)
    P, N, K, D = par.means.shape
    J = len(rec.durations_)
    mu = par.means[:, None].expand(P, J, N, K, D).clone()
    mu[..., 1] += torch.as_tensor(rec.speed_shift_)
    mvn = torch.distributions.MultivariateNormal(mu, par.covs[:, None].expand(P, J, N, K, D,
                                                                               D))
    rng = np.random.default_rng(3)
    for t, v, f in rng.uniform([0.0, 0.0, -1.0], [6.0, 1.2, 1.0], (5, 3)):
        got = rec.bank.emissions(t, np.array([v, f]))  # (P, J, N), K == 1
        tau = t / rec.durations_
        x = torch.as_tensor(np.stack(np.broadcast_arrays(tau, v, f), -1))  # (J, D)
        want = mvn.log_prob(x[None, :, None, None, :])[..., 0].numpy()
        assert np.allclose(got, want, rtol=1e-10, atol=1e-8)


def test_start_density_is_the_demos_start_gaussian():
    """Where each primitive's demos start (absolute): mean and ML covariance plus the
    floor, and its closed-form density; equal starts tell the primitives nothing."""
    rng = np.random.default_rng(1)
    line = np.column_stack([np.zeros(20), np.linspace(0.0, 1.0, 20)])
    a0 = rng.normal([1.0, 2.0], 0.05, (6, 2))
    demos = {"a": [(np.zeros(0), line + s) for s in a0],
             "b": [(np.zeros(0), line + [-1.0, 0.0]) for _ in range(4)]}
    pm = PositionModel.from_system(_Stub([], demos), ("a", "b"), {}, floor=0.01)
    floor = (0.01 * 1.0) ** 2
    S = np.cov(a0.T, bias=True) + floor * np.eye(2)
    assert np.allclose(pm.start_mean[0], a0.mean(0)) and np.allclose(pm.start_cov[0], S)
    x = np.array([1.02, 1.97])
    r = x - a0.mean(0)
    want = -0.5 * r @ np.linalg.inv(S) @ r - 0.5 * np.log(np.linalg.det(S)) - np.log(2 * np.pi)
    lp = pm.start_log_prob(*x)
    assert lp[0] == pytest.approx(want, rel=1e-12)
    assert lp[1] < lp[0] - 1e3  # "b" starts 2 m away, within 1 cm


def test_demo_paths_is_the_mixture_over_demos_at_the_same_time():
    """Against the mixture written out: each demo's displacement interpolated at the
    sample's time since the start (held after its end), isotropic Gaussian, weights a
    kernel in the environment normalised per primitive."""
    from phmm_pyro.online import DemoPaths

    rng = np.random.default_rng(2)
    demos, durs = {}, {}
    for p, sign in (("a", 1.0), ("b", -1.0)):
        demos[p], durs[p] = [], []
        for _ in range(3):
            n, T, box = int(rng.integers(20, 40)), rng.uniform(2.0, 4.0), rng.uniform(1, 3)
            u = np.linspace(0.0, 1.0, n)
            xy = np.column_stack([sign * 0.1 * box * u ** 2, 2.0 * u]) + rng.normal(0, 1, 2)
            demos[p].append((np.array([box]), xy))
            durs[p].append(T)
    stub = _Stub(["box_size"], demos)
    stub.demo_stats = {p: {"durations": durs[p]} for p in demos}
    dp = DemoPaths.from_system(stub, ("a", "b"), {"box_size": 2.0}, sigma=0.05,
                               bandwidth=0.5)
    stream = [(0.0, 0.0, 0.0), (0.7, 0.01, 0.5), (1.9, 0.05, 1.3), (5.0, 0.2, 2.0)]
    for t, x, y in stream:
        dp.update(t, (x, y))
    E = np.array([e[0] for p in demos for e, _ in demos[p]])
    h = 0.5 * E.std()
    length = np.mean([np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()
                      for p in demos for _, xy in demos[p]])
    s2 = (0.05 * length) ** 2
    for i, p in enumerate(("a", "b")):
        logw = np.array([-0.5 * ((e[0] - 2.0) / h) ** 2 for e, _ in demos[p]])
        logw -= np.logaddexp.reduce(logw)
        terms = []
        for (_e, xy), T, lw in zip(demos[p], durs[p], logw, strict=True):
            d = xy - xy[0]
            tt = np.linspace(0.0, T, len(d))
            acc = 0.0
            for t, x, y in stream:
                r = np.array([np.interp(t, tt, d[:, 0]), np.interp(t, tt, d[:, 1])])
                acc += -0.5 * ((x - r[0]) ** 2 + (y - r[1]) ** 2) / s2 - np.log(2 * np.pi * s2)
            terms.append(lw + acc)
        assert dp.log_prob()[i] == pytest.approx(np.logaddexp.reduce(terms), rel=1e-10)
    # Without the demos' durations (older model files) there is no such channel.
    del stub.demo_stats["b"]["durations"]
    assert DemoPaths.from_system(stub, ("a", "b"), {"box_size": 2.0}) is None
