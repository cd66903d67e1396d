"""Parametrisations of f that transfer between primitives (issue 12): layouts, theta's
naming / modifying words, the GMM with one component per primitive, the few-demo protocol,
and the held-out primitive through the shared model against ground truth."""

import warnings

import numpy as np
import pytest
import torch

from phmm_pyro.data import ground_truth, make_navigation_dataset
from phmm_pyro.dependency import GMMDependency, make_dependency
from phmm_pyro.evaluation import trajectory_errors
from phmm_pyro.invariants import InvariantEncoder
from phmm_pyro.library import few_demo_dataset, fit_library
from phmm_pyro.models import ConvergenceWarning, THMMParams, TimeBasedHMM
from phmm_pyro.models.phmm_query import with_pooled_speed
from phmm_pyro.phmm import ParametricHMM, ThetaDesign, make_layout

HELD_OUT = "go behind the box left"
# model=generalized: what transfers (README, "parametric tHMM")
GENERALIZED = {"dependency": "gmm_groups",
               "phmm_kwargs": {"parametrisation": "effects", "anchor": True}}
PRIMS = ("turn left", "go behind the box right", "go to the left of the box", HELD_OUT)


def _quiet_fit(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return fit_library(*args, **kwargs)


@pytest.fixture(scope="module")
def small():
    return make_navigation_dataset(seed=3, n_per_primitive=18, primitives=PRIMS)


@pytest.fixture(scope="module")
def generalized(small):
    return _quiet_fit(small, holdout=[HELD_OUT], **GENERALIZED)


def _random_params(rng, N=5, D=3, lead=()):
    trans = torch.zeros(*lead, N, N, dtype=torch.float64)
    stay = torch.as_tensor(rng.uniform(0.7, 0.98, (*lead, N)))
    idx = torch.arange(N)
    trans[..., idx, idx] = stay
    trans[..., idx[:-1], idx[:-1] + 1] = 1 - stay[..., :-1]
    means = torch.as_tensor(rng.normal(size=(*lead, N, 1, D)))
    means[..., 1] = means[..., 1].abs() + 0.2  # speed > 0
    means[..., 2] = torch.sign(means[..., 2]) * (means[..., 2].abs() + 0.3)  # |heading| > 0
    A = torch.as_tensor(rng.normal(size=(*lead, N, 1, D, D)))
    covs = A @ A.transpose(-1, -2) + 0.1 * torch.eye(D, dtype=torch.float64)
    return THMMParams(trans, torch.ones(*lead, N, 1, dtype=torch.float64), means, covs)


@pytest.mark.parametrize("parametrisation", ["state", "relative"])
def test_layout_round_trip(parametrisation, rng):
    """decode(encode(lambda_d)) is lambda_d (with e = 0 the gains are exact ratios)."""
    bar = _random_params(rng)
    demos = _random_params(rng, lead=(4,))
    lay = make_layout(bar, parametrisation=parametrisation, signed_floor=0.0)
    f = lay.encode(demos, bar)
    assert f.shape == (4, lay.size) and len(lay.names()) == lay.size
    log_dur, means, covs = lay.decode(f, bar)
    stay = torch.diagonal(demos.trans, dim1=-2, dim2=-1)
    torch.testing.assert_close(log_dur, -torch.log1p(-stay))
    torch.testing.assert_close(means, demos.means)
    torch.testing.assert_close(covs, demos.covs)


def test_relative_changes_agree_between_mirrored_primitives(rng):
    """Mirroring (heading -> -heading) flips a state-indexed additive change but not a
    relative one: cause (b) of the failed transfer."""
    bar = _random_params(rng)
    demos = _random_params(rng, lead=(3,))

    def mirror(p):
        m = p.means.clone()
        m[..., 2] = -m[..., 2]
        sign = torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)
        c = p.covs * sign[:, None] * sign[None, :]
        return THMMParams(p.trans, p.weights, m, c)

    rel = make_layout(bar, parametrisation="relative")
    f, f_m = rel.encode(demos, bar), make_layout(mirror(bar), parametrisation="relative"
                                                 ).encode(mirror(demos), mirror(bar))
    torch.testing.assert_close(f, f_m)
    st = make_layout(bar, parametrisation="state")
    heading = [i for i, n in enumerate(st.names()) if n.startswith("mean[") and
               n.endswith(",2]")]
    d, d_m = st.encode(demos, bar)[:, heading], st.encode(mirror(demos), mirror(bar))[:, heading]
    torch.testing.assert_close(d, -d_m)


def _seq(enc, t, xy):
    return np.column_stack([t, enc.encode(t, xy).values])


def test_effects_coordinates_measure_speed_duration_and_lateral_slope():
    """A demo replayed 0.6x faster has log duration ratio log 0.6 and log speed gain
    -log 0.6 against the slower one; a detour twice as wide has slope gain ~2."""
    enc = InvariantEncoder("heading")
    t, xy = ground_truth(HELD_OUT, None, 2.0)
    seqs = [_seq(enc, t, xy), _seq(enc, 0.6 * t, xy)]
    thmm = TimeBasedHMM(n_states=6, time_axis="phase").fit(seqs[:1])
    lay = make_layout(thmm.params_, parametrisation="effects")
    f = lay.encode(thmm.params_, thmm.params_, thmm=thmm, sequences=seqs).numpy()
    assert f[1, 0] - f[0, 0] == pytest.approx(np.log(0.6), abs=0.02)
    assert f[1, 1] - f[0, 1] == pytest.approx(-np.log(0.6), abs=0.02)
    assert f[1, 2] == pytest.approx(f[0, 2], abs=0.01)
    t4, xy4 = ground_truth(HELD_OUT, None, 4.0)
    g = lay.encode(thmm.params_, thmm.params_, thmm=thmm,
                   sequences=[seqs[0], _seq(enc, t4, xy4)]).numpy()
    assert (1 + g[1, 2]) / (1 + g[0, 2]) == pytest.approx(2.0, rel=0.1)
    # decode(0) is the trained model; the slope gain keeps 0 and 90 degrees fixed
    log_dur, means, covs = lay.decode(torch.zeros(1, lay.size, dtype=torch.float64),
                                      thmm.params_)
    torch.testing.assert_close(means[0], thmm.params_.means)
    torch.testing.assert_close(covs[0], thmm.params_.covs)
    bar = thmm.params_
    h = bar.means.clone()
    h[0, 0, 2], h[1, 0, 2] = 0.0, 0.5 * np.pi - 1e-9
    p = THMMParams(bar.trans, bar.weights, h, bar.covs)
    _, m2, _ = lay.decode(torch.tensor([[0.0, 0.0, 1.5]], dtype=torch.float64), p)
    assert m2[0, 0, 0, 2] == 0.0 and m2[0, 1, 0, 2] == pytest.approx(0.5 * np.pi, abs=1e-6)
    with pytest.raises(ValueError, match="pass thmm and sequences"):
        lay.encode(bar, bar)


def test_theta_design_splits_naming_and_modifying_words():
    # components: [word:a, word:b, word:fast, env:box]; 'a' and 'b' name the primitives
    th1 = np.array([[1, 0, 0, 1.0], [1, 0, 1, 2.0]])
    th2 = np.array([[0, 1, 0, 3.0], [0, 1, 1, 1.0]])
    d = ThetaDesign.from_groups("interactions", [th1, th2])
    assert d.modifiers == [2, 3] and d.naming == [0, 1]
    z = d.transform(th1)
    np.testing.assert_array_equal(z, [[0, 1, 0, 0, 1, 0], [1, 2, 1, 0, 2, 0]])
    assert d.given([2]) == [0]
    assert d.given([0, 2]) == [0, 2]  # fast, fast x a
    assert ThetaDesign.from_groups("modifiers", [th1, th2]).transform(th2).shape == (2, 2)
    np.testing.assert_array_equal(ThetaDesign("all").transform(th1), th1)
    with pytest.raises(ValueError, match="theta_words"):
        ThetaDesign("nouns")


def test_gmm_groups_one_component_per_primitive_independent_of_seed(rng):
    theta = np.concatenate([np.c_[np.zeros(30), rng.uniform(1, 3, 30)],
                            np.c_[np.ones(30), rng.uniform(1, 3, 30)]])
    f = np.where(theta[:, :1] == 0, 1.0, -1.0) * theta[:, 1:] + 0.01 * rng.normal(size=(60, 1))
    groups = ["a"] * 30 + ["b"] * 30
    preds = []
    for seed in (0, 1):
        g = GMMDependency(init="groups", max_iter=0, reg=1e-6, seed=seed).fit(theta, f, groups)
        assert g.weights_.shape == (2,)
        preds.append(g.predict(np.array([[0.0, 2.5], [1.0, 2.5]])))
        gw = g.group_weights(np.array([[0.0, 2.0]]))[0]
        assert next(iter(gw)) == "a" and gw["a"] > 0.99
    np.testing.assert_array_equal(preds[0], preds[1])
    np.testing.assert_allclose(preds[0][:, 0], [2.5, -2.5], atol=0.02)  # each its own line
    assert make_dependency("gmm_groups").init == "groups"
    with pytest.raises(ValueError, match="group label"):
        GMMDependency(init="groups").fit(theta, f)


def test_few_demo_dataset(small):
    few = few_demo_dataset(small, HELD_OUT, 2, env={"box_size": 2.0})
    kept = list(few.by_primitive(HELD_OUT))
    assert len(kept) == 2 and all(d.sentence == HELD_OUT and d.env["box_size"] == 2.0
                                  for d in kept)
    assert len(few.by_primitive("turn left")) == len(small.by_primitive("turn left"))
    with pytest.raises(ValueError, match="fewer than n_demos"):
        few_demo_dataset(small, HELD_OUT, 3, env={"box_size": 2.0})  # 18 demos: 2 such
    with pytest.raises(ValueError, match="unknown primitive"):
        few_demo_dataset(small, "jump", 3)


@pytest.mark.parametrize("parametrisation", ["state", "relative", "effects"])
def test_none_is_the_thmm_for_every_parametrisation(small, parametrisation):
    lib = _quiet_fit(small.select(["turn left"]), dependency="none",
                     sharing="per_primitive", phmm_kwargs={"parametrisation": parametrisation})
    p = lib.phmms["turn left"]
    par = p.parameters(lib.theta("turn left fast", {"box_size": 2.0})[0]).params.index(0)
    bar = p.thmm.params_
    torch.testing.assert_close(par.means, bar.means)
    torch.testing.assert_close(torch.diagonal(par.trans), torch.diagonal(bar.trans))


def test_anchor_cancels_the_shared_models_response_to_naming_words(generalized, small):
    """Averaged over the primitive's own demos, the anchored change is the primitive's own
    mean offset, whatever the shared model says about its naming words."""
    p = generalized.phmms[HELD_OUT]
    f = (p.predict_f(torch.as_tensor(p.theta_)) - p.f_anchor_).numpy()
    np.testing.assert_allclose(f.mean(0), 0.0, atol=1e-10)


def test_held_out_primitive_through_the_shared_model(generalized):
    """The paper's protocol on a small library: durations ordered, lateral extent growing
    with the box, and the held-out primitive close to ground truth in range."""
    lib = generalized
    errs = []
    for a in (None, "fast", "slow"):
        for box in (1.0, 2.0, 3.0):
            s = HELD_OUT if a is None else f"{HELD_OUT} {a}"
            m = lib.generate(HELD_OUT, lib.theta(s, {"box_size": box})[0])
            t, xy = ground_truth(HELD_OUT, a, box)
            e = trajectory_errors(m.xy, m.duration, xy, t[-1])
            errs.append((e["position_error_pct"], e["duration_error_pct"]))
    errs = np.array(errs)
    print(f"held-out: position {errs[:, 0].mean():.2f} %, duration {errs[:, 1].mean():.2f} %")
    assert errs[:, 0].mean() < 3.0 and errs[:, 1].mean() < 5.0
    dur = [lib.generate(HELD_OUT, lib.theta(s, {"box_size": 2.0})[0]).duration
           for s in (f"{HELD_OUT} fast", HELD_OUT, f"{HELD_OUT} slow")]
    assert dur[0] < dur[1] < dur[2]
    ext = [np.abs(lib.generate(HELD_OUT, lib.theta(HELD_OUT, {"box_size": b})[0]).xy[:, 0]
                  ).max() for b in (0.8, 1, 2, 3, 4, 5)]
    assert np.all(np.diff(ext) > 0)
    gw = lib.phmms[HELD_OUT].parameters(lib.theta(HELD_OUT, {"box_size": 2.0})[0],
                                        group_weights=True).group_weights[0]
    assert next(iter(gw)) == "go behind the box right"  # its closest-named primitive


@pytest.mark.slow
def test_new_primitive_from_three_plain_demos():
    data = few_demo_dataset(make_navigation_dataset(seed=1), HELD_OUT, 3,
                            env={"box_size": 2.0})
    lib = _quiet_fit(data, holdout=[HELD_OUT], **GENERALIZED)
    errs, ext = [], []
    for a in (None, "fast", "slow"):
        for box in (1.0, 2.0, 3.0, 5.0):
            s = HELD_OUT if a is None else f"{HELD_OUT} {a}"
            m = lib.generate(HELD_OUT, lib.theta(s, {"box_size": box})[0])
            t, xy = ground_truth(HELD_OUT, a, box)
            e = trajectory_errors(m.xy, m.duration, xy, t[-1])
            errs.append((e["position_error_pct"], e["duration_error_pct"]))
            if a is None:
                ext.append(np.abs(m.xy[:, 0]).max())
    errs = np.array(errs)
    assert errs[:, 0].mean() < 4.0 and errs[:, 1].mean() < 8.0
    assert np.all(np.diff(ext) > 0)


def test_phmm_rejects_unknown_theta_words(small):
    lib = _quiet_fit(small.select(["turn left"]), dependency="none", sharing="per_primitive")
    with pytest.raises(ValueError, match="theta_words"):
        ParametricHMM(lib.phmms["turn left"].thmm, theta_words="nouns")


def test_state_round_trip_keeps_parametrisation_design_and_anchor(small):
    """A PHMM with the effects parametrisation and an interactions design, saved through
    its state and loaded, gives the same parameters for any query."""
    from phmm_pyro.serialization import (
        dependency_from_state,
        dependency_state,
        phmm_from_state,
        phmm_state,
    )

    lib = _quiet_fit(small, holdout=[HELD_OUT], dependency="gmm_groups",
                     phmm_kwargs={"parametrisation": "effects", "anchor": True,
                                  "theta_words": "interactions"})
    p = lib.phmms[HELD_OUT]
    arrays, meta = phmm_state(p, "p")
    darrays, dmeta = dependency_state(p.dependency, "d")
    arrays.update(darrays)
    q = phmm_from_state(arrays, meta, "p")
    q.set_dependency(dependency_from_state(arrays, dmeta, "d"))
    assert q.parametrisation == "effects" and q.design.mode == "interactions"
    theta = np.stack([lib.theta(f"{HELD_OUT} slow", {"box_size": b})[0] for b in (1.0, 4.5)])
    a, b = p.parameters(theta), q.parameters(theta)
    for x, y in zip(a.params, b.params, strict=True):
        torch.testing.assert_close(x, y)
    assert a.extrapolated == b.extrapolated == [[], ["env:box_size"]]


POOLED = {"dependency": "gmm_groups",
          "phmm_kwargs": {"parametrisation": "effects", "anchor": True, "speed": "pooled"}}


@pytest.fixture(scope="module")
def pooled(small):
    return _quiet_fit(small, holdout=[HELD_OUT], **POOLED)


def test_pooled_speed_recovers_the_adverbs_and_no_box_effect(pooled):
    """The scenario's walker speed is normal_speed / factor whatever the primitive and the
    box (fast 0.6, slow 1.6): the pooled slopes are the log speed ratios and the box slope
    is near 0; the intercepts are shrunk together (every primitive walks at one speed)."""
    lib = pooled
    coef = lib.phmms["turn left"].speed_coef_.numpy()
    fast, slow, box = (lib.index_of(n) for n in ("word:fast", "word:slow", "env:box_size"))
    assert coef[fast] == pytest.approx(np.log(1 / 0.6), abs=0.06)
    assert coef[slow] == pytest.approx(np.log(1 / 1.6), abs=0.06)
    assert abs(coef[box]) < 0.02
    # One shared coefficient vector, and the words naming primitives never enter it.
    for p in lib.phmms.values():
        assert np.array_equal(p.speed_coef_.numpy(), coef)
    naming = [lib.index_of(f"word:{w}") for w in ("turn", "behind", "left")]
    assert np.all(coef[naming] == 0)
    # Plain speeds at the reference: the same walker in every primitive (within 3 %).
    speeds = [np.exp(p.speed_intercept_[0].item()) * p.layout.profile_speed(p.thmm)
              for p in lib.phmms.values()]
    assert max(speeds) / min(speeds) < 1.03


def test_pooled_speed_keeps_the_path_and_orders_durations(pooled):
    """Only the speed changes: the path length (log duration ratio + log speed gain) is
    the dependency's; durations are ordered fast < none < slow at every box."""
    for name in (HELD_OUT, "turn left"):
        theta = np.stack([pooled.theta(s, {"box_size": b})[0]
                          for s in (f"{name} fast", name, f"{name} slow") for b in (1.0, 3.0)])
        p = pooled.phmms[name]
        fp = with_pooled_speed(p, torch.zeros(len(theta), p.layout.size, dtype=torch.float64)
                               + torch.tensor([0.3, 0.1, 0.0], dtype=torch.float64),
                               torch.as_tensor(theta), None)
        assert torch.allclose(fp[:, 0] + fp[:, 1], torch.full((len(theta),), 0.4,
                                                              dtype=torch.float64))
        dur = [pooled.generate(name, t).duration for t in theta]
        assert dur[0] < dur[2] < dur[4] and dur[1] < dur[3] < dur[5]


def test_pooled_speed_needs_effects_and_survives_the_model_file(pooled, small, tmp_path):
    with pytest.raises(ValueError, match="effects"):
        ParametricHMM(pooled.phmms["turn left"].thmm, parametrisation="state", speed="pooled")
    with pytest.raises(ValueError, match="speed"):
        ParametricHMM(pooled.phmms["turn left"].thmm, parametrisation="effects", speed="x")
    from phmm_pyro import MotionLanguageSystem

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        system = MotionLanguageSystem.fit(small.select(["turn left", HELD_OUT]),
                                          holdout=[HELD_OUT], **POOLED)
    system.save(tmp_path / "m.safetensors")
    back = MotionLanguageSystem.load(tmp_path / "m.safetensors")
    for s in (f"{HELD_OUT} fast", "turn left slow"):
        a = system.generate(s, env={"box_size": 2.5})
        b = back.generate(s, env={"box_size": 2.5})
        assert a.duration == pytest.approx(b.duration, rel=1e-12)
        assert back.library.phmms["turn left"].speed == "pooled"


@pytest.mark.slow
def test_experiment_and_tables_scripts(tmp_path, monkeypatch, capsys):
    """benchmarks/phmm_experiment.py on one seed and configuration, then phmm_tables.py on
    its CSV: the README rows, with the configuration's label and mean +- std cells."""
    import sys
    from pathlib import Path

    bench = Path(__file__).resolve().parents[1] / "benchmarks"
    monkeypatch.syspath_prepend(str(bench))
    out = tmp_path / "x.csv"
    monkeypatch.setattr(sys, "argv", [
        "phmm_experiment.py", f"out={out}", "seeds=[0]", "parametrisations=[effects]",
        "theta_words=[all]", "dependencies=[gmm_groups]", "sharings=[shared]",
        "speeds=[pooled]", "protocols=[paper]", "first_implementation=false"])
    import phmm_experiment
    import phmm_tables

    phmm_experiment.main()
    capsys.readouterr()
    phmm_tables.main([str(out)])
    text = capsys.readouterr().out
    rows = [line for line in text.splitlines() if "pooled speed" in line]
    # the main table, the worst-primitive table, the reference table (with its reference
    # and features columns) and the protocol table (with the worst queries)
    assert len(rows) == 4
    assert all(line.startswith("| default | effects, gmm_groups") for line in rows[:2])
    assert rows[2].startswith("| default | demo | heading | effects, gmm_groups"), rows[2]
    assert rows[3].startswith("| default | demo | heading | paper | effects, gmm_groups"), \
        rows[3]
    assert f"({HELD_OUT}" in rows[3] and "seed 0)" in rows[3]
    assert " ± " in rows[0] and "5/5/5" not in rows[0] and "1/1/1" in rows[0]
