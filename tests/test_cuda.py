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
