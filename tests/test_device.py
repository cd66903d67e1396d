"""Device discipline of the PHMM without a GPU (issue 18): every preset (3 parametrisations
x 4 dependencies x 2 sharings) goes through the fit of its samples and dependency, decode,
parameters, the distribution, the adapted parameters and generation under a trap for tensors created on the wrong device: a
``TorchFunctionMode`` that records every torch factory call (``zeros``, ``full``,
``tensor``, ``as_tensor`` of non-tensor data, ``arange``, ...) made from the package's code
without an explicit ``device`` (on a GPU such a tensor would land on the CPU). Torch's
``set_default_device("meta")`` is not usable for this: Pyro's own ``Unit`` distribution
calls ``torch.as_tensor`` on its input, which then copies the model's tensors to ``meta``.
``decode`` also runs on real ``meta`` tensors."""

import itertools
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.overrides import TorchFunctionMode

from phmm_pyro.distributions import TimeBasedHMMDistribution
from phmm_pyro.library import fit_library
from phmm_pyro.models import ConvergenceWarning

PARAMETRISATIONS = ("state", "relative", "effects")
DEPENDENCIES = ("none", "linear", "gmm", "gmm_groups")
SHARINGS = ("shared", "per_primitive")
PRESETS = list(itertools.product(PARAMETRISATIONS, DEPENDENCIES, SHARINGS))
PRIMS = ("turn left", "go behind the box left", "go to the right of the box")


@pytest.fixture(scope="module")
def setting():
    from conftest import small_thmms

    return small_thmms(PRIMS)


def _fit(setting, parametrisation, dependency, sharing):
    data, _, thmms = setting
    kw = {"parametrisation": parametrisation, "anchor": True}
    if parametrisation == "effects":
        kw["speed"] = "pooled"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return fit_library(data, dependency=dependency, sharing=sharing, phmm_kwargs=kw,
                           holdout=["go behind the box left"] if sharing == "shared" else [],
                           thmms=thmms)


PACKAGE = str(Path(__file__).resolve().parents[1] / "phmm_pyro")
FACTORIES = {torch.zeros, torch.ones, torch.full, torch.empty, torch.tensor, torch.as_tensor,
             torch.arange, torch.eye, torch.linspace, torch.logspace, torch.rand, torch.randn,
             torch.randint, torch.triu_indices, torch.tril_indices, torch.scalar_tensor}


class WrongDeviceTrap(TorchFunctionMode):
    """Records ``file:line function`` of every factory call without ``device`` made
    directly from the package (``as_tensor`` / ``tensor`` of a tensor keep its device)."""

    def __init__(self):
        super().__init__()
        self.calls = []

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in FACTORIES and kwargs.get("device") is None and not (
                func in (torch.as_tensor, torch.tensor) and args and
                isinstance(args[0], torch.Tensor)):
            frame = sys._getframe(1)
            while frame is not None and f"{Path('torch')}/" in frame.f_code.co_filename \
                    and PACKAGE not in frame.f_code.co_filename:
                frame = frame.f_back
            if frame is not None and frame.f_code.co_filename.startswith(PACKAGE):
                self.calls.append(f"{frame.f_code.co_filename[len(PACKAGE) + 1:]}:"
                                  f"{frame.f_lineno} {func.__name__}")
        return func(*args, **kwargs)


def test_trap_catches_a_factory_call_without_device():
    """The trap itself: ops' left_to_right_mask with device=None is flagged, with a device
    it is not."""
    from phmm_pyro.ops.thmm import left_to_right_mask

    with WrongDeviceTrap() as trap:
        left_to_right_mask(3, "cpu")
        assert trap.calls == []
        left_to_right_mask(3)
    assert len(trap.calls) == 1 and trap.calls[0].startswith("ops/thmm.py")


def _on_cpu(*tensors):
    for t in tensors:
        assert t.device.type == "cpu", t.device


@pytest.mark.parametrize(("parametrisation", "dependency", "sharing"), PRESETS)
def test_preset_creates_no_tensor_on_the_default_device(setting, parametrisation, dependency,
                                                         sharing):
    with WrongDeviceTrap() as fit_trap:  # the fit of the samples and the dependency
        lib = _fit(setting, parametrisation, dependency, sharing)
    assert fit_trap.calls == [], sorted(set(fit_trap.calls))
    _, seqs, _ = setting
    prim = "go behind the box left"
    p = lib.phmms[prim]
    # The first demo's own theta and one with another box (a far-off theta, e.g. slow at
    # box 4 for a fast demo, makes Pyro's DiscreteHMM underflow to -inf where the tHMM's
    # scaled recursion gives -7000: not a device matter).
    thetas = np.stack([p.theta_[0], p.theta_[0] + np.eye(len(p.theta_[0]))[-1] * 0.5])
    theta_grad = torch.as_tensor(thetas[:1]).clone().requires_grad_(True)
    seq = seqs[prim][0]
    f_cpu = torch.as_tensor(p.f_[:3]) + p.f_offset_
    x = p.thmm.transform(seq)
    with WrongDeviceTrap() as trap:
        _on_cpu(*p.layout.decode(f_cpu, p.lambda_bar))
        par = p.parameters(thetas, group_weights=True)
        _on_cpu(*par.params)
        marginal = p.parameters(thetas, given=[lib.index_of("word:fast")])
        _on_cpu(*marginal.params)
        d = p.distribution(thetas, duration=x.shape[0])
        assert isinstance(d, TimeBasedHMMDistribution)
        lp = d.log_prob(x)
        ll = p.log_likelihood(seq, theta_grad)[0]
        # f = 0 does not depend on theta (but the pooled speed of ``effects`` does).
        depends = dependency != "none" or parametrisation == "effects"
        assert ll.requires_grad == depends
        g = torch.autograd.grad(ll, theta_grad)[0] if depends else torch.zeros(1)
        adapted = p.adapted_parameters()
        _on_cpu(lp, ll, g, *adapted)
        t, mean, cov, _ = p.generate(thetas[0])
    assert trap.calls == [], sorted(set(trap.calls))
    assert torch.isfinite(lp).all() and torch.isfinite(g).all()
    assert adapted.means.shape[0] == len(p.f_) and np.isfinite(mean).all()


@pytest.mark.parametrize("parametrisation", PARAMETRISATIONS)
def test_decode_on_meta_tensors(setting, parametrisation):
    """The layouts' decode on tensors that live on ``meta``: every output there too."""
    lib = _fit(setting, parametrisation, "linear", "per_primitive")
    p = lib.phmms["turn left"]
    bar = p.lambda_bar.to("meta")
    p.layout.to("meta")
    try:
        f = torch.zeros(2, p.layout.size, dtype=torch.float64, device="meta")
        for out in p.layout.decode(f, bar):
            assert out.device.type == "meta"
    finally:
        p.layout.to("cpu")
