"""The parametric tHMM: f samples, dependency models, valid parameters, the paper's
experiment orderings."""

import warnings

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from phmm_pyro.data import ground_truth
from phmm_pyro.dependency import GMMDependency, LinearDependency, NoDependency, make_dependency
from phmm_pyro.evaluation import trajectory_errors
from phmm_pyro.library import fit_library
from phmm_pyro.models import ConvergenceWarning, left_to_right_mask
from phmm_pyro.ops import mvn_log_prob

HELD_OUT = "go behind the box left"


@pytest.fixture(scope="module")
def shared(navigation):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return fit_library(navigation, dependency="gmm", sharing="shared", holdout=[HELD_OUT])


@pytest.fixture(scope="module")
def plain(navigation):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return fit_library(navigation, dependency="none", sharing="per_primitive")


def test_own_adapted_parameters_reproduce_each_demo(plain, navigation):
    """Generating from lambda_d reproduces demo d: the bound on any dependency model."""
    errs = []
    for name, p in plain.phmms.items():
        for i, d in enumerate(navigation.by_primitive(name)):
            t, mean, _ = p.thmm.generate(params=p.adapted_.index(i))
            xy = plain.encoder.decode(t, mean[:, 0], mean[:, 1], plain.starts[name])
            e = trajectory_errors(xy, t[-1], d.xy, d.duration)
            errs.append((e["position_error_pct"], e["duration_error_pct"]))
    errs = np.array(errs)
    print(f"own-demo regeneration over {len(errs)} demos: position mean "
          f"{errs[:, 0].mean():.2f}% max {errs[:, 0].max():.2f}%, duration max "
          f"{errs[:, 1].max():.2e}%")
    assert errs[:, 0].mean() < 3.0 and errs[:, 0].max() < 8.0
    assert errs[:, 1].max() < 0.1  # MLE transitions reproduce each demo's duration


def test_adapted_parameters_keep_left_to_right_structure(plain):
    p = plain.phmms["turn left"]
    forbidden = ~left_to_right_mask(p.thmm.n_states)
    assert torch.all(p.adapted_.trans[:, forbidden] == 0)
    np.testing.assert_allclose(p.f_.mean(0), 0.0, atol=1e-9)  # centred within the primitive


def test_none_generates_exactly_the_thmm(plain):
    p = plain.phmms["go to the right of the box"]
    theta, _ = plain.theta("go to the right of the box fast", {"box_size": 3.0})
    t, mean, cov, par = p.generate(theta)
    t0, mean0, cov0 = p.thmm.generate()
    np.testing.assert_array_equal(t, t0)
    np.testing.assert_allclose(mean, mean0, rtol=1e-12, atol=1e-12)
    for a, b in zip(par.params.index(0), p.thmm.params_, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_dependencies_recover_an_exact_linear_function(rng):
    theta = np.column_stack([rng.integers(0, 2, size=(150, 3)), rng.uniform(1, 3, 150)])
    W = rng.normal(size=(4, 20))
    f = theta @ W + 0.3
    lin = LinearDependency(alpha=0.0).fit(theta, f)
    q = np.column_stack([rng.integers(0, 2, size=(10, 3)), rng.uniform(1, 3, 10)])
    np.testing.assert_allclose(lin.predict(q), q @ W + 0.3, atol=1e-6)
    gmm = GMMDependency(n_components=8, reg=1e-3).fit(theta, f)
    err = np.abs(gmm.predict(q) - (q @ W + 0.3)).max()
    assert err < 0.05 * np.abs(f).max(), err
    assert np.all(np.diff(gmm.history_) >= -1e-8 * np.abs(gmm.history_[1:]).max())
    # The last log-likelihood is the fitted mixture's (an independent evaluation of the
    # mixture density in standardised units).
    z = torch.as_tensor((np.c_[f, theta] - gmm.mean_.numpy()) / gmm.std_.numpy())
    lp = torch.logsumexp(torch.log(gmm.weights_) + mvn_log_prob(z[:, None], gmm.means_,
                                                                 gmm.covs_), -1).sum()
    assert gmm.history_[-1] == pytest.approx(float(lp), rel=1e-10)
    np.testing.assert_array_equal(NoDependency().fit(theta, f).predict(q), 0.0)


def test_marginal_queries_condition_on_a_subset(rng):
    theta = np.column_stack([rng.integers(0, 2, size=(200, 2)), rng.uniform(1, 3, 200)])
    f = np.column_stack([5 * theta[:, 0] - 5 * theta[:, 1], theta[:, 2]])
    for kind in ("linear", "gmm"):
        dep = make_dependency(kind).fit(theta, f)
        on = dep.predict([1, 0, 0], given=[0, 1])[0]
        off = dep.predict([0, 1, 0], given=[0, 1])[0]
        assert on[0] > 3 and off[0] < -3, (kind, on, off)
        # the unknown box size is marginalised: about its mean, 2
        assert abs(on[1] - 2) < 0.3 and abs(off[1] - 2) < 0.3


@settings(max_examples=40, deadline=None)
@given(words=st.lists(st.booleans(), min_size=12, max_size=12),
       box=st.one_of(st.floats(-1e6, 1e6), st.sampled_from([0.0, 1e-9, 50.0, -50.0])))
def test_parameters_valid_for_any_theta(shared, words, box):
    theta = np.array([*map(float, words), box])
    for name in (HELD_OUT, "turn left"):
        par = shared.phmms[name].parameters(theta)
        p = par.params
        for x in p:
            assert torch.isfinite(x).all()
        stay = torch.diagonal(p.trans, dim1=-2, dim2=-1)
        assert torch.all((stay > 0) & (stay < 1))
        rows = p.trans.sum(-1)[:, :-1]
        torch.testing.assert_close(rows, torch.ones_like(rows))
        assert torch.all(torch.linalg.eigvalsh(p.covs) > 0)
        torch.testing.assert_close(p.covs, p.covs.transpose(-1, -2))
        if not 1 <= box <= 3:
            assert "env:box_size" in par.extrapolated[0]
        motion = shared.generate(name, theta)
        assert np.isfinite(motion.xy).all() and 0 < motion.duration < 60


def _extent(motion):
    return float(np.abs(motion.xy[:, 0]).max())


def test_paper_experiment_orderings(shared):
    """Generalized GMM dependency fitted without 'go behind the box left' (docs/design.md s. 8)."""
    lib = shared
    dur = {}
    for adverb in (None, "fast", "slow"):
        sentence = HELD_OUT if adverb is None else f"{HELD_OUT} {adverb}"
        theta, _ = lib.theta(sentence, {"box_size": 2.0})
        dur[adverb] = lib.generate(HELD_OUT, theta).duration
    assert dur["fast"] < dur[None] < dur["slow"], dur
    extents = []
    for box in (0.8, 1, 2, 3, 4, 5):
        theta, _ = lib.theta(HELD_OUT, {"box_size": box})
        extents.append(_extent(lib.generate(HELD_OUT, theta)))
    assert np.all(np.diff(extents) > 0), extents
    # Marginal queries (Fig. 8): condition on the adverbs only.
    fast, slow = lib.index_of("word:fast"), lib.index_of("word:slow")
    theta, _ = lib.theta(HELD_OUT, {"box_size": 2.0})
    marg = {}
    for key, (vf, vs) in {"fast": (1, 0), None: (0, 0), "slow": (0, 1)}.items():
        q = theta.copy()
        q[fast], q[slow] = vf, vs
        marg[key] = lib.generate(HELD_OUT, q, given=[fast, slow]).duration
    assert marg["fast"] < marg[None] < marg["slow"], marg


def test_group_weights_report_training_primitives(shared):
    theta, _ = shared.theta(HELD_OUT, {"box_size": 2.0})
    par = shared.phmms[HELD_OUT].parameters(theta, group_weights=True)
    weights = par.group_weights[0]
    assert HELD_OUT not in weights
    assert sum(weights.values()) == pytest.approx(1.0)
    assert len(weights) == 6


def test_per_primitive_seen_primitive_close_to_ground_truth(navigation):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        lib = fit_library(navigation.select(["go to the left of the box"]), dependency="gmm",
                          sharing="per_primitive")
    errs = []
    for adverb in (None, "fast", "slow"):
        for box in (1.0, 2.0, 3.0):
            sentence = "go to the left of the box" + ("" if adverb is None else f" {adverb}")
            theta, _ = lib.theta(sentence, {"box_size": box})
            m = lib.generate("go to the left of the box", theta)
            t, xy = ground_truth("go to the left of the box", adverb, box)
            errs.append(trajectory_errors(m.xy, m.duration, xy, t[-1]))
    pos = np.mean([e["position_error_pct"] for e in errs])
    dur = np.mean([e["duration_error_pct"] for e in errs])
    print(f"per-primitive GMM, 'go to the left of the box' in range: {pos:.2f}% position, "
          f"{dur:.2f}% duration")
    assert pos < 5.0 and dur < 10.0


def test_lasa_duration_as_continuous_theta():
    """Real data: with each demo's duration as theta, the PHMM predicts a held-out demo's
    duration better than the plain tHMM (leave-one-demo-out; the benchmark reports all 30
    shapes)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from lasa_duration import leave_one_out, with_duration_theta

    from phmm_pyro.data import load_lasa

    data = with_duration_theta(load_lasa(["GShape", "Sine"], rate=50.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        table = leave_one_out(data, data.primitives)
    print(table.round(2).to_string(index=False))
    assert (table.phmm_duration_error_pct < table.thmm_duration_error_pct).all()


def test_adapted_parameters_are_the_demo_models(plain):
    """The contract the online recognizer uses: ``adapted_parameters()`` is each demo's
    lambda_d (here the one-step adaptation, decoded from its f and projected), on the
    model's device, and ``lambda_bar`` the trained tHMM."""
    p = plain.phmms["turn left"]
    got = p.adapted_parameters()
    assert got.means.shape[0] == len(p.f_) and got.means.device == p.device
    torch.testing.assert_close(got.means, p.adapted_.means, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(torch.diagonal(got.trans, dim1=-2, dim2=-1),
                               torch.diagonal(p.adapted_.trans, dim1=-2, dim2=-1),
                               rtol=1e-9, atol=1e-12)
    # Covariances: the demo's own, or raised to the eigenvalue floor.
    floor = p.eig_floor * torch.linalg.eigvalsh(p.lambda_bar.covs)[..., 0]
    own = torch.linalg.eigvalsh(p.adapted_.covs)[..., 0] >= floor
    torch.testing.assert_close(got.covs[own], p.adapted_.covs[own], rtol=1e-9, atol=1e-12)
    assert torch.all(torch.linalg.eigvalsh(got.covs)[..., 0] >= floor * (1 - 1e-9))
    assert p.lambda_bar is p.thmm.params_


def test_parametrisation_and_infer_import_no_higher_layer():
    """theta -> lambda (parametrisation/) and the inference routines (infer/) import only
    ops, distributions and each other: never the estimators (models/), the library or the
    system."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "phmm_pyro"
    allowed = {"parametrisation": ("ops", "parametrisation"),
               "infer": ("ops", "distributions", "infer")}
    for layer, ok in allowed.items():
        for path in (root / layer).rglob("*.py"):
            depth = len(path.relative_to(root).parts) - 1
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.level:
                    parts = path.relative_to(root).parts[:depth - node.level + 1]
                    target = ".".join([*parts, *(node.module or "").split(".")]).strip(".")
                    assert target.split(".")[0] in ok, (str(path), target)
                if isinstance(node, ast.Import | ast.ImportFrom) and not getattr(node, "level", 0):
                    names = [a.name for a in node.names] if isinstance(node, ast.Import) \
                        else [node.module]
                    assert not any(n.startswith("phmm_pyro") for n in names), (str(path), names)
