"""Library-level fitting of PHMMs: the dependency models (shared or per primitive) and the
pooled speed model of the ``effects`` parametrisation."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ..parametrisation import ThetaDesign
from ..parametrisation.dependency import make_dependency, within_primitive_slopes

__all__ = ["fit_dependency", "fit_pooled_speed"]


def fit_dependency(phmms: Mapping, kind="gmm", sharing: str = "shared",
                   holdout: Sequence[str] = (), **kwargs) -> dict:
    """Fit dependency models for several primitives' PHMMs (with samples already fitted).

    ``kind``: a model name for :func:`~phmm_pyro.parametrisation.dependency.make_dependency`
    (with ``kwargs``) or a factory returning a new unfitted model.

    ``sharing="shared"``: one model on the samples of all primitives not in ``holdout``
    (the paper's generalized parameter model), used by every primitive, held-out ones
    included. ``sharing="per_primitive"``: one model per primitive on its own samples.
    Returns name -> dependency model.
    """
    if isinstance(kind, str):
        def new():
            return make_dependency(kind, **kwargs)
    else:
        if kwargs:
            raise TypeError("pass either a dependency name with keyword arguments or a factory")
        new = kind
    if sharing not in ("shared", "per_primitive"):
        raise ValueError(f"sharing must be 'shared' or 'per_primitive', got {sharing!r}")
    unknown = set(holdout) - set(phmms)
    if unknown:
        raise ValueError(f"holdout names unknown primitives {sorted(unknown)}")
    speeds = {p.speed for p in phmms.values()}
    if len(speeds) > 1:
        raise ValueError(f"the PHMMs of one library must share one speed model, got "
                         f"{sorted(speeds)}")
    modes = {p.theta_words for p in phmms.values()}
    sizes = {p.layout.size for p in phmms.values()}
    if len(modes) > 1 or len(sizes) > 1:
        raise ValueError("the PHMMs of one library must share theta_words and the "
                         f"parametrisation's size; got {sorted(modes)} and {sorted(sizes)}")
    mode = modes.pop()
    train = [n for n in phmms if n not in set(holdout)]
    names = next(iter(phmms.values())).theta_names  # None: every component is seen
    out = {}
    if sharing == "per_primitive":
        # Within one primitive the naming words are constant: only the modifiers inform.
        design = ThetaDesign.from_groups("all" if mode == "all" else "modifiers",
                                         [p.theta_ for p in phmms.values()], names)
        for name, p in phmms.items():
            dep = new().fit(design.transform(p.theta_), p.f_, groups=[name] * len(p.f_))
            p.set_dependency(dep, design, (p.theta_.min(0), p.theta_.max(0)),
                             (p.f_.min(0), p.f_.max(0)))
            out[name] = dep
    else:
        if not train:
            raise ValueError("every primitive is held out; nothing to fit the shared model on")
        design = ThetaDesign.from_groups(mode, [phmms[n].theta_ for n in train], names)
        theta = np.concatenate([phmms[n].theta_ for n in train])
        f = np.concatenate([phmms[n].f_ for n in train])
        groups = [n for n in train for _ in range(len(phmms[n].f_))]
        dep = new().fit(design.transform(theta), f, groups=groups)
        for name, p in phmms.items():
            p.set_dependency(dep, design, (theta.min(0), theta.max(0)), (f.min(0), f.max(0)))
            out[name] = dep
    if speeds == {"pooled"}:
        fit_pooled_speed(phmms, train)
    return out


def fit_pooled_speed(phmms: Mapping, train: Sequence[str], ridge: float = 1e-3) -> np.ndarray:
    """The log speed of every primitive as one linear effect of theta's modifiers shared by
    the primitives ``train``, with partially pooled intercepts; set on every PHMM.

    Per demo d of primitive p, ``y_d = log v_d`` (its mean speed). The slopes ``beta`` are
    the within-primitive estimator over ``train`` (samples and theta centred on each
    primitive's means, so the words naming a primitive do not enter); ``ridge`` is relative
    to each modifier's within-primitive variance. Each primitive's intercept, its mean
    ``y`` moved to a common reference theta, is shrunk towards the training primitives'
    mean by the empirical-Bayes factor ``tau^2 / (tau^2 + s^2 / n_p)`` (``tau^2`` the
    between-primitive variance of the intercepts beyond their noise, ``s^2`` the residual
    variance, ``n_p`` the primitive's demos): primitives that walk at one speed share it,
    and a primitive taught from three demos borrows it; primitives whose speeds truly
    differ keep their own. Sets the tensors ``speed_coef_`` (over theta), ``speed_centre_``
    (the reference theta) and ``speed_intercept_`` (the log speed gain over the primitive's
    trained profile at the reference). Returns the slopes.
    """
    if not train:
        raise ValueError("no primitive to pool the speed model over")
    X = np.concatenate([phmms[n].theta_ - phmms[n].theta_.mean(0) for n in train])
    y = np.concatenate([phmms[n].f_[:, 1] - phmms[n].f_[:, 1].mean() for n in train])
    coef, mods = within_primitive_slopes(X, y, ridge)
    dof = max(len(y) - len(train) - mods.size, 1)
    s2 = float(((y - X @ coef) ** 2).sum() / dof)
    ref = np.concatenate([phmms[n].theta_ for n in train]).mean(0)
    ref[~np.isin(np.arange(len(ref)), mods)] = 0.0  # only modifiers move the speed
    # Each primitive's mean log speed at the reference: its trained profile's mean speed,
    # the mean gain of its demos over it, moved along the slopes.
    log_profile = {n: math.log(p.layout.profile_speed(p.thmm)) for n, p in phmms.items()}
    level = {n: log_profile[n] + float(p.f_[:, 1].mean()) + p.f_offset_[1].item() +
             float((ref - p.theta_.mean(0)) @ coef) for n, p in phmms.items()}
    noise = {n: s2 / len(p.f_) for n, p in phmms.items()}
    a = np.array([level[n] for n in train])
    centre = float(a.mean())
    tau2 = max(float(a.var(ddof=1)) - float(np.mean([noise[n] for n in train])), 0.0) \
        if len(train) > 1 else np.inf
    for name, p in phmms.items():
        # tau^2 / (tau^2 + s^2 / n): 1 keeps the primitive's own level, 0 the shared one.
        total = tau2 + noise[name]
        k = 1.0 if not np.isfinite(tau2) else (tau2 / total if total > 0 else 0.0)
        p.speed_coef_ = p._tensor(coef)
        p.speed_centre_ = p._tensor(ref)
        p.speed_intercept_ = p._tensor([centre + k * (level[name] - centre) -
                                        log_profile[name]])
    return coef
