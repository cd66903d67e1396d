"""theta -> lambda(theta) in NumPy (a NumPy theta on a CPU model, as generation asks) gives
the torch path's parameters, flags and reports to round-off, for every parametrisation and
dependency model, with every component of theta known and with some marginalised
(:mod:`phmm_pyro.parametrisation.arrays`)."""

import itertools
import warnings

import numpy as np
import pytest
import torch

from phmm_pyro.library import fit_library
from phmm_pyro.models import ConvergenceWarning
from phmm_pyro.parametrisation.arrays import use_numpy

PRIMS = ("turn left", "go behind the box left", "go to the right of the box")
PRESETS = list(itertools.product(("state", "relative", "effects"),
                                 ("none", "linear", "gmm", "gmm_groups")))


@pytest.fixture(scope="module")
def setting():
    from conftest import small_thmms

    data, _, thmms = small_thmms(PRIMS)
    return data, thmms


def test_which_path():
    assert use_numpy(np.zeros((1, 3)), "cpu") and use_numpy([[0.0, 1.0]], "cpu")
    assert not use_numpy(torch.zeros(1, 3), "cpu")  # a tensor: torch (autograd, Pyro)
    assert not use_numpy(np.zeros((1, 3)), "meta")  # another device: torch


@pytest.mark.parametrize(("parametrisation", "dependency"), PRESETS)
def test_numpy_parameters_equal_torch(setting, parametrisation, dependency):
    data, thmms = setting
    kw = {"parametrisation": parametrisation, "anchor": True}
    if parametrisation == "effects":
        kw["speed"] = "pooled"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        lib = fit_library(data, dependency=dependency, sharing="shared", phmm_kwargs=kw,
                          holdout=["go behind the box left"], thmms=thmms)
    box = lib.index_of("env:box_size")
    for p in lib.phmms.values():
        # the demos' own theta, a far box (clipped durations / f), a box below the range
        e = np.eye(p.theta_.shape[1])[box]
        thetas = np.concatenate([p.theta_[:3], p.theta_[:2] + 20.0 * e, p.theta_[:1] - 3.0 * e])
        known = [i for i in range(thetas.shape[1]) if i != box]
        for given in (None, known, []):
            a = p.parameters(thetas, given, group_weights=True)
            b = p.parameters(torch.as_tensor(thetas), given, group_weights=True)
            for x, y in zip(a.params, b.params, strict=True):
                assert isinstance(x, torch.Tensor) and x.dtype == y.dtype == torch.float64
                assert x.shape == y.shape
                torch.testing.assert_close(x, y, rtol=1e-12, atol=1e-12)
            assert a.extrapolated == b.extrapolated
            for flag in ("duration_clipped", "covariance_floored", "f_clipped"):
                assert isinstance(getattr(a, flag), np.ndarray)
                np.testing.assert_array_equal(getattr(a, flag), getattr(b, flag))
            assert a.group_weights == b.group_weights
            z, g = p.design.transform(thetas), p.design.given(given)
            np.testing.assert_allclose(p.dependency.predict(z, g), p.dependency.predict(
                torch.as_tensor(z), g).numpy(), rtol=1e-12, atol=1e-12)
    # the far box reaches the bounds somewhere (so the clipping branches were compared)
    if dependency != "none":
        flags = [p.parameters(p.theta_[:1] + 20.0 * np.eye(p.theta_.shape[1])[box])
                 for p in lib.phmms.values()]
        assert any(f.duration_clipped.any() or f.f_clipped.any() for f in flags)
