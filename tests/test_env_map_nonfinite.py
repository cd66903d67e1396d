"""env_map where the likelihood is zero or its gradient not finite (found through the
page: a 3-D describe raised 'GMR responsibilities are not finite' from a NaN env that
L-BFGS-B stepped to after a NaN gradient)."""

import numpy as np
import pytest

import phmm_pyro.infer.map as map_mod


def _patch(monkeypatch, f):
    calls = []

    def make(*_a, **_k):
        def g(e):
            assert np.isfinite(e).all(), f"called at a non-finite env {e}"
            calls.append(float(e[0]))
            return f(e)
        return g

    monkeypatch.setattr(map_mod, "env_log_likelihood_and_grad", make)
    monkeypatch.setattr(map_mod, "_grid_start", lambda *a, **k: (np.array([0.5]), -np.inf))
    return calls


def _run(start, low=0.0, high=2.0):
    return map_mod.env_map(None, None, None, np.array([np.nan]), [low], [high], [start])


def test_a_nan_gradient_at_the_start_returns_the_start(monkeypatch):
    calls = _patch(monkeypatch, lambda e: (-10.0 - (e[0] - 1.0) ** 2, np.array([np.nan])))
    env, ll = _run(0.35)
    assert env.tolist() == [0.35] and ll == pytest.approx(-10.0 - 0.65 ** 2)
    assert calls  # evaluated, never at NaN (asserted in the patch)


def test_zero_likelihood_everywhere_is_returned_not_raised(monkeypatch):
    _patch(monkeypatch, lambda e: (-np.inf, np.array([np.nan])))
    env, ll = _run(0.35)
    assert env.tolist() == [0.35] and ll == -np.inf


def test_a_region_of_zero_likelihood_is_stepped_around(monkeypatch):
    # Finite with a finite slope below 1.2, zero likelihood above: the maximum at 1.0 is
    # found from 0.2 although a line search may probe beyond 1.2.
    def f(e):
        x = e[0]
        if x > 1.2:
            return -np.inf, np.array([np.nan])
        return -(x - 1.0) ** 2, np.array([-2.0 * (x - 1.0)])

    _patch(monkeypatch, f)
    env, ll = _run(0.2)
    assert env[0] == pytest.approx(1.0, abs=1e-4) and ll > -1e-7
