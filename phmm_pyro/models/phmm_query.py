"""theta -> lambda(theta) for a fitted :class:`~phmm_pyro.models.phmm.ParametricHMM`: the
dependency's prediction bounded, anchored and offset (:func:`bounded_change`), decoded by
the layout and projected onto valid parameters (:func:`parameterise`), with the reports of
extrapolation and clipping. A NumPy theta on a CPU model is computed in NumPy, a tensor in
torch (autograd): the same functions (:mod:`phmm_pyro.parametrisation.arrays`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..ops.thmm import THMMParams
from ..parametrisation import project
from ..parametrisation.arrays import namespace, numpy_view, use_numpy
from ..parametrisation.dependency import pooled_speed

__all__ = ["F_BOUND", "Parameterisation", "bounded_change", "fitted_as", "parameterise",
           "with_pooled_speed"]

# A predicted change of f is kept within F_BOUND ranges of the training samples on either
# side of them: far beyond, an extrapolating dependency gives nonsense (a log speed gain of
# 1e5 at box size -4e5), well inside it, box 5 from boxes 1-3 is left alone.
F_BOUND = 2.0

@dataclass
class Parameterisation:
    """tHMM parameters for queries theta, projected onto valid values.

    Attributes
    ----------
    params : THMMParams with a leading dimension Q (one model per query), on the model's
        device, differentiable with respect to a theta tensor that requires grad
    extrapolated : list of list of str
        Per query, the theta components outside their training range (empty: in range).
    duration_clipped : ndarray (Q,) bool
        A state's duration hit the bound.
    covariance_floored : ndarray (Q,) bool
        A covariance eigenvalue was raised to the floor.
    group_weights : list of dict, optional
        Which training primitives the dependency leaned on (``group_weights=True``).
    f_clipped : ndarray (Q,) bool
        The predicted change left the bound ``F_BOUND`` ranges of the dependency's training
        samples around them (far extrapolation) and was clipped.
    """

    params: THMMParams
    extrapolated: list
    duration_clipped: np.ndarray
    covariance_floored: np.ndarray
    group_weights: list | None = field(default=None)
    f_clipped: np.ndarray | None = field(default=None)


def bounded_change(p, theta, given=None):
    """f(theta) (Q, M) as the layout decodes it: the dependency's prediction bounded,
    anchored, offset, and (``speed="pooled"``) the pooled speed; and the (Q,) bool
    array of queries whose prediction was clipped. Torch for a tensor theta, NumPy for
    a NumPy one (:mod:`phmm_pyro.parametrisation.arrays`)."""
    fit = fitted_as(p, isinstance(theta, np.ndarray))
    f = p.predict_f(theta, given)
    xp = namespace(f)
    clipped = np.zeros(f.shape[0], dtype=bool) if xp is np else \
        torch.zeros(f.shape[0], dtype=torch.bool, device=f.device)
    if p.dependency.kind != "none":
        low, high = fit("_f_bounds")
        centred = f - fit("f_anchor_")
        bounded = xp.minimum(xp.maximum(centred, low), high)
        # (Comparing before and after the bounds, not bounded + anchor with f, whose
        # round-off flagged queries well inside them.)
        clipped = (bounded != centred).any(-1)
        # The primitive's own mean adaptation offset is the intercept of its dependency
        # (kept out of the centred samples, so a shared model never learns it); the
        # anchor removes the dependency's mean response over this primitive's demos.
        f = bounded + fit("f_offset_")
    if p.speed == "pooled":
        f = with_pooled_speed(p, f, theta, given)
    return f, clipped


def with_pooled_speed(p, f, theta, given=None):
    """f (Q, M) with the PHMM's pooled log speed gain (``speed="pooled"``,
    :func:`~phmm_pyro.parametrisation.dependency.pooled_speed`) for theta (Q, P); torch or
    NumPy as ``f``."""
    if getattr(p, "speed_coef_", None) is None:
        raise RuntimeError("speed='pooled' but no pooled speed model was fitted; fit "
                           "the library (fit_dependency) first")
    numpy = isinstance(f, np.ndarray)
    fit = fitted_as(p, numpy)
    known = None
    if given is not None:
        known = np.isin(np.arange(theta.shape[1]), list(given))
        known = known if numpy else torch.as_tensor(known, device=f.device)
    return pooled_speed(f, theta if numpy else p._tensor(theta), fit("speed_coef_"),
                        fit("speed_centre_"), fit("speed_intercept_")[0], known)


def fitted_as(p, numpy: bool):
    """``attr -> `` the PHMM's fitted tensor ``attr``, or its cached NumPy view."""
    if numpy:
        return lambda attr: numpy_view(p, attr, getattr(p, attr))
    return lambda attr: getattr(p, attr)


def parameterise(p, theta, given=None, group_weights: bool = False) -> Parameterisation:
    """Valid tHMM parameters for each query theta (Q, P) (or one theta (P,)).

    ``theta``: array-like or a tensor (a tensor that requires grad gives parameters
    differentiable with respect to it). ``group_weights=True`` also reports which
    training primitives the dependency model's responsibilities lean on. A NumPy theta
    on a CPU model is computed in NumPy (the same functions, no gradient; the parameters
    are returned as tensors all the same).
    """
    p.check_ready()
    numpy = use_numpy(theta, p.device)
    if numpy:
        theta = np.asarray(theta, dtype=np.float64)
    else:
        theta = p._tensor(theta)
    theta = theta[None] if theta.ndim == 1 else theta
    P = len(p.theta_range_[0])
    if theta.ndim != 2 or theta.shape[1] != P:
        raise ValueError(f"expected theta with {P} components, got shape "
                         f"{tuple(theta.shape)}")
    f, f_clipped = bounded_change(p, theta, given)
    if not bool(namespace(f).isfinite(f).all()):
        raise FloatingPointError("the dependency model returned non-finite values")
    fit = fitted_as(p, numpy)
    bar = p.thmm.params_
    if numpy:
        bar = THMMParams(*(numpy_view(p, f"bar.{k}", v)
                           for k, v in bar._asdict().items()))
        if getattr(p.layout, "numpy_decode", False):
            raw = p.layout.decode(f, bar)
        else:  # a torch-only layout: decoded in torch
            raw = tuple(np.ascontiguousarray(r.numpy()) for r in p.layout.decode(
                torch.from_numpy(f), p.thmm.params_))
    else:
        raw = p.layout.decode(f, bar)
    proj = project(*raw, bar, fit("state_duration_range_"), p.duration_bound,
                   numpy_view(p, "floor", p._eig_floor) if numpy else
                   p._eig_floor, p.thmm.end_state)
    lo, hi = p.theta_range_
    q = theta if numpy else theta.detach().cpu().numpy()
    out = (q < lo - 1e-12) | (q > hi + 1e-12)
    names = p.theta_names or [f"theta[{i}]" for i in range(P)]
    known = range(P) if given is None else given
    extra = [[names[i] for i in known if row[i]] for row in out]
    gw = None
    if group_weights and getattr(p.dependency, "groups_", None) is not None:
        gw = p.dependency.group_weights(p.design.transform(q),
                                           p.design.given(given))
    if numpy:
        params = THMMParams(*(torch.from_numpy(a) for a in proj.params))
        return Parameterisation(params, extra, proj.duration_clipped,
                                proj.covariance_floored, gw, f_clipped)
    flags = torch.stack([proj.duration_clipped, proj.covariance_floored, f_clipped]).cpu()
    return Parameterisation(proj.params, extra, flags[0].numpy(), flags[1].numpy(), gw,
                            flags[2].numpy())
