"""The pipeline on CUDA (skipped without a GPU): tensors stay on the device, both E-step
backends agree there, and the results match the CPU ones."""

import warnings

import numpy as np
import pytest
import torch

from phmm_pyro import TimeBasedHMM, fit_thmms
from phmm_pyro.distributions import TimeBasedHMMDistribution
from phmm_pyro.models import ConvergenceWarning

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")


def _seqs(navigation, primitive, n=8):
    from phmm_pyro.invariants import InvariantEncoder

    enc = InvariantEncoder("heading")
    return [np.column_stack([d.t, enc.encode(d.t, d.xy).values])
            for d in navigation.by_primitive(primitive)[:n]]


def test_thmm_fit_on_cuda_equals_cpu(navigation):
    seqs = {p: _seqs(navigation, p) for p in ("turn left", "go straight")}
    out = {}
    for device, backend in (("cpu", "numpy"), ("cuda", "numpy"), ("cuda", "pyro")):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            out[device, backend] = fit_thmms(seqs, n_states=6, max_iter=10, tol=0.0,
                                             device=device, backend=backend)
    ref = out["cpu", "numpy"]
    for key in (("cuda", "numpy"), ("cuda", "pyro")):
        for name, m in out[key].items():
            assert m.params_.means.device.type == "cuda"
            np.testing.assert_allclose(m.history_, ref[name].history_, rtol=1e-8)
    m = out["cuda", "pyro"]["turn left"]
    assert TimeBasedHMM().resolved_backend("cuda") == "pyro"
    d = m.distribution(duration=100)
    x = d.sample()
    assert x.device.type == "cuda" and torch.isfinite(x).all()
    cpu = TimeBasedHMMDistribution(m.params_.to("cpu"), duration=100)
    assert float(d.log_prob(x)) == pytest.approx(float(cpu.log_prob(x.cpu())), rel=1e-10)
    t, mean, cov = m.generate()
    assert np.isfinite(mean).all()


def test_pipeline_on_cuda(navigation, tmp_path):
    from phmm_pyro.library import fit_library

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        lib = fit_library(navigation, dependency="gmm", sharing="per_primitive",
                          thmm_kwargs={"device": "cuda"})
    p = lib.phmms["go behind the box left"]
    assert p.thmm.params_.means.device.type == "cuda"
    theta, _ = lib.theta("go behind the box left slow", {"box_size": 2.0})
    motion = lib.generate("go behind the box left", theta)
    assert np.isfinite(np.asarray(motion.xy)).all()


PRESETS = [(a, b, c) for a in ("state", "relative", "effects")
           for b in ("none", "linear", "gmm", "gmm_groups") for c in ("shared", "per_primitive")]
PRIMS = ("turn left", "go behind the box left", "go to the right of the box")


@pytest.fixture(scope="module")
def small_thmms():
    from phmm_pyro.data import make_navigation_dataset
    from phmm_pyro.invariants import InvariantEncoder

    data = make_navigation_dataset(seed=5, n_per_primitive=9, primitives=PRIMS)
    enc = InvariantEncoder("heading")
    seqs = {p: [np.column_stack([d.t, enc.encode(d.t, d.xy).values])
                for d in data.by_primitive(p)] for p in PRIMS}
    out = {}
    for device in ("cpu", "cuda"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            out[device] = fit_thmms(seqs, n_states=4, time_axis="phase", max_iter=15,
                                    tol=0.0, device=device, backend="numpy")
    return data, seqs, out


@pytest.mark.parametrize(("parametrisation", "dependency", "sharing"), PRESETS)
def test_every_preset_on_cuda_equals_cpu(small_thmms, parametrisation, dependency, sharing):
    """Fit, parameters, distribution (with autograd), adapted parameters and generation of
    every preset stay on the GPU and give the CPU's numbers."""
    from phmm_pyro.library import fit_library

    data, seqs, thmms = small_thmms
    kw = {"parametrisation": parametrisation, "anchor": True}
    if parametrisation == "effects":
        kw["speed"] = "pooled"
    prim = "go behind the box left"
    res = {}
    for device in ("cpu", "cuda"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            lib = fit_library(data, dependency=dependency, sharing=sharing, phmm_kwargs=kw,
                              holdout=[prim] if sharing == "shared" else [],
                              thmms=thmms[device])
        p = lib.phmms[prim]
        theta = np.stack([p.theta_[0], p.theta_[0] + 0.5 * np.eye(len(p.theta_[0]))[-1]])
        par = p.parameters(theta)
        th = torch.as_tensor(theta[:1], device=device).requires_grad_(True)
        ll = p.log_likelihood(seqs[prim][0], th)[0]
        grad = torch.autograd.grad(ll, th)[0] if ll.requires_grad else torch.zeros_like(th)
        adapted = p.adapted_parameters()
        for t in (*par.params, ll, grad, *adapted, p.f_offset_, p.f_anchor_,
                  *p.state_duration_range_):
            assert t.device.type == device
        t, mean, _, _ = p.generate(theta[0])
        res[device] = [x.detach().cpu().numpy() for x in (*par.params, ll, grad, *adapted)] + \
            [mean]
    for a, b in zip(res["cpu"], res["cuda"], strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-7, atol=1e-9)
