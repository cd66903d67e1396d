"""The PHMM is differentiable end to end (issue 18): for the ``model=generalized`` preset
and for ``model=per_primitive dependency=gmm``, autograd's gradient of a demo's
log-likelihood with respect to the environment equals a central difference, ``describe``
with the environment unknown refines its estimate with it, and NUTS runs on the PHMM's
``env`` site with it. No finite-difference code is left in the package."""

import ast
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from phmm_pyro.data import make_navigation_dataset
from phmm_pyro.distributions import TimeBasedHMMDistribution
from phmm_pyro.library import fit_library
from phmm_pyro.models import ConvergenceWarning

PRIMS = ("turn left", "go behind the box right", "go to the left of the box",
         "go behind the box left")
PRESETS = {"generalized": ["model=generalized"],
           "per_primitive_gmm": ["model=per_primitive", "dependency=gmm"]}


def _preset_library(overrides, data):
    """A library fitted with exactly the preset's dependency, sharing and PHMM settings (the
    command line's composition), on a small dataset with 5 states."""
    from hydra.utils import instantiate

    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.train import _phmm_kwargs

    cfg = compose_config("train", overrides)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return fit_library(data, n_states=5, dependency=instantiate(cfg.dependency),
                           sharing=cfg.sharing.mode, holdout=list(cfg.holdout),
                           phmm_kwargs=_phmm_kwargs(cfg))


@pytest.fixture(scope="module")
def data():
    return make_navigation_dataset(seed=3, n_per_primitive=12, primitives=PRIMS)


@pytest.fixture(scope="module", params=list(PRESETS))
def preset(request, data):
    lib = _preset_library(PRESETS[request.param], data)
    return request.param, lib


def _seq(lib, d):
    return np.column_stack([d.t, lib.encoder.encode(d.t, d.xy).values])


def test_presets_are_what_they_say(preset):
    name, lib = preset
    p = lib.phmms["turn left"]
    assert p.parametrisation == "effects" and p.speed == "pooled" and p.anchor
    if name == "generalized":
        assert lib.sharing == "shared" and p.dependency.init == "groups"
    else:
        assert lib.sharing == "per_primitive" and p.dependency.init == "kmeans"


@pytest.mark.parametrize("prim", ["turn left", "go behind the box left"])
def test_log_likelihood_gradient_equals_central_difference(preset, data, prim):
    _, lib = preset
    p = lib.phmms[prim]
    d = list(data.by_primitive(prim))[1]
    seq = _seq(lib, d)
    theta = torch.as_tensor(lib.theta(d.sentence, {"box_size": d.env["box_size"] + 0.3})[0])
    env = theta[-1:].clone().requires_grad_(True)
    ll = p.log_likelihood(seq, torch.cat([theta[:-1], env])[None])[0]
    # The distribution's log_prob is the tHMM's score under lambda(theta).
    assert ll.item() == pytest.approx(
        p.thmm.score_under(seq, p.parameters(theta).params)[0], rel=1e-10)
    (grad,) = torch.autograd.grad(ll, env)
    # Central differences at h and h / 2, Richardson-extrapolated (error O(h^4)): the
    # log-likelihood carries ~1e-12 relative round-off, so steps much below 1e-3 measure
    # the noise, and at 1e-3 a plain central difference still has ~1e-6 truncation error.

    def central(h):
        with torch.no_grad():
            up, down = theta.clone(), theta.clone()
            up[-1] += h
            down[-1] -= h
            return ((p.log_likelihood(seq, up[None])[0] - p.log_likelihood(seq, down[None])[0])
                    / (2 * h)).item()

    h = 2e-3
    cd = (4 * central(h / 2) - central(h)) / 3
    print(f"{prim}: autograd {grad.item():.10g}, central difference {cd:.10g}")
    assert abs(grad.item()) > 1e-3  # the environment matters to the likelihood
    assert grad.item() == pytest.approx(cd, rel=1e-5)


def test_theta_to_lambda_gradient_reaches_every_parameter(preset):
    """d lambda / d env is non-zero for the durations and the means (the box moves both)."""
    _, lib = preset
    p = lib.phmms["go behind the box left"]
    theta = torch.as_tensor(lib.theta("go behind the box left", {"box_size": 2.2})[0])
    theta.requires_grad_(True)
    par = p.parameters(theta).params
    for part in (torch.diagonal(par.trans, dim1=-2, dim2=-1), par.means):
        (g,) = torch.autograd.grad(part.sum(), theta, retain_graph=True)
        assert torch.isfinite(g).all() and g[-1].abs() > 0


def test_describe_with_unknown_environment_refines_by_the_gradient(preset, data, monkeypatch):
    """describe's estimate of an unknown box size is the grid's best refined by bounded
    L-BFGS with autograd gradients: its likelihood is at least the grid's, and inside the
    bounds the gradient there is ~0."""
    import phmm_pyro.infer.map as map_module
    from phmm_pyro.describe import describe_motion
    from phmm_pyro.language import BigramModel, MotionLanguageModel

    _, lib = preset
    calls = []
    real_grad = map_module.torch.autograd.grad

    def counting_grad(*a, **k):
        calls.append(1)
        return real_grad(*a, **k)

    monkeypatch.setattr(map_module.torch.autograd, "grad", counting_grad)
    mlm = MotionLanguageModel(n_latent=2).fit([d.primitive for d in data], data.sentences)
    bigram = BigramModel().fit(data.sentences)
    sentences = {p: data.by_primitive(p).sentences for p in data.primitives}
    d = list(make_navigation_dataset(seed=8, n_per_primitive=3,
                                     primitives=("go behind the box left",)))[1]
    kw = dict(unknown={"box_size": np.linspace(0.5, 3.5, 7)}, training_sentences=sentences)
    grid = describe_motion(lib, mlm, bigram, d.t, d.xy, refine=False, **kw)
    assert not calls
    r = describe_motion(lib, mlm, bigram, d.t, d.xy, **kw)
    assert calls and r.primitive == grid.primitive
    assert r.log_likelihood >= grid.log_likelihood - 1e-9
    box = r.env["box_size"]
    p = lib.phmms[r.primitive]
    theta = torch.as_tensor(r.theta).clone().requires_grad_(True)
    (g,) = real_grad(p.log_likelihood(_seq(lib, d), theta[None])[0], theta)
    lo, hi = 0.5, 3.5  # the grid's range
    print(f"true box {d.env['box_size']}, grid {grid.env['box_size']}, refined {box:.4f}, "
          f"d ll / d box {g[-1].item():.3g}")
    assert lo <= box <= hi
    if lo + 1e-6 < box < hi - 1e-6:
        assert abs(g[-1].item()) < 1e-2 * max(1.0, abs(r.log_likelihood) / 100)


def test_nuts_on_the_env_site_runs_with_autograd(preset, data):
    from pyro import poutine
    from pyro.infer.inspect import get_model_relations

    from phmm_pyro.infer import env_posterior_nuts
    from phmm_pyro.ops import single_thread

    _, lib = preset
    p = lib.phmms["go behind the box left"]
    d = list(data.by_primitive("go behind the box left"))[2]
    seq, words = _seq(lib, d), lib.vocabulary.encode(d.sentence)[0]
    args = (seq, words, [0.5], [3.5])
    tr = poutine.trace(p.pyro_model).get_trace(*args, temperature=50.0)
    assert isinstance(tr.nodes["obs"]["fn"], TimeBasedHMMDistribution)
    assert get_model_relations(p.pyro_model, model_args=args)["sample_sample"]["obs"] == ["env"]
    with single_thread():
        s = env_posterior_nuts(p, *args, num_samples=8, warmup_steps=8, temperature=50.0)
    assert s.shape == (8, 1) and np.isfinite(s).all()
    assert ((s >= 0.5) & (s <= 3.5)).all() and s.std() > 0


def test_no_finite_difference_code_in_the_package():
    """No custom autograd Function (the old finite-difference likelihood was one) and no
    finite-difference helper anywhere in phmm_pyro."""
    root = Path(__file__).resolve().parents[1] / "phmm_pyro"
    for path in root.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                bases = [ast.unparse(b) for b in node.bases]
                assert not any(b.endswith("autograd.Function") for b in bases), (path, node.name)
                assert "FiniteDifference" not in node.name, path
            if isinstance(node, ast.FunctionDef):
                assert "finite_diff" not in node.name.lower(), (path, node.name)
