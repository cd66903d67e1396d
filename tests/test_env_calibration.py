"""Per-feature calibration of the environment posterior: one likelihood temperature per
feature (a diagonal temperature matrix), chosen feature by feature on held-out demos; what
NUTS does with several; the per-feature print of ``phmm-describe``."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.stats import truncnorm

LOW, HIGH = np.array([0.5, 0.0]), np.array([3.5, 2.5])
SD = np.array([0.02, 0.01])  # untempered posterior sds of the two features
NEEDED = np.array([9.0, 144.0])  # the temperatures the truths' spread calls for


def _pieces(n=60, seed=0, rho=0.5):
    """Laplace pieces of two correlated features, the second far more over-confident
    (truths spread sqrt(NEEDED) times the untempered sds around the MAPs)."""
    from phmm_pyro.infer.env_posterior import EnvLaplace

    rng = np.random.default_rng(seed)
    cov = np.array([[SD[0] ** 2, rho * SD[0] * SD[1]], [rho * SD[0] * SD[1], SD[1] ** 2]])
    H = -np.linalg.inv(cov)
    maps = np.column_stack([rng.uniform(1.5, 2.5, n), rng.uniform(1.0, 1.5, n)])
    truths = maps + rng.standard_normal((n, 2)) * np.sqrt(NEEDED) * SD
    return [EnvLaplace(m, 0.0, H, LOW, HIGH) for m in maps], truths


def _scipy_coverage(pieces, truths, k, tau):
    """Feature k's coverage of the central 90 % intervals of N(map_k, tau sd_k^2) truncated
    to its range (scipy: an independent reference)."""
    hits = []
    for lap, t in zip(pieces, truths, strict=True):
        sd = np.sqrt(tau) * SD[k]
        d = truncnorm((LOW[k] - lap.map[k]) / sd, (HIGH[k] - lap.map[k]) / sd,
                      loc=lap.map[k], scale=sd)
        lo, hi = d.ppf([0.05, 0.95])
        hits.append(lo <= t[k] <= hi)
    return float(np.mean(hits))


def test_each_feature_gets_the_smallest_temperature_covering_it():
    """Two features of different identifiability: the temperatures differ (about the
    spread each needs), each the smallest (to the search's 1 %) whose intervals cover 90 %
    of that feature's truths (by scipy's truncated normal), and the coverage reported per
    feature is the one at its own temperature."""
    from phmm_pyro.infer.env_posterior import choose_temperature

    pieces, truths = _pieces()
    tau, cov, wid = choose_temperature(pieces, truths)
    assert tau.shape == (2,)
    assert tau[1] > 4 * tau[0]  # 16x apart in truth
    for k in range(2):
        assert NEEDED[k] / 4 < tau[k] < NEEDED[k] * 4, tau
        assert cov[k] == pytest.approx(_scipy_coverage(pieces, truths, k, tau[k]), abs=1e-12)
        assert cov[k] >= 0.9
        assert _scipy_coverage(pieces, truths, k, tau[k] / 1.01) < 0.9
    # one scalar for both (the smallest covering every feature) widens the first feature's
    # intervals: what per-feature calibration removes
    from phmm_pyro.infer.env_posterior import coverage

    one, w_one = coverage(pieces, truths, float(tau.max()))
    assert w_one.mean(0)[0] > 1.5 * wid[0]
    assert one.mean(0)[0] >= cov[0]


def test_a_feature_interval_depends_on_its_own_temperature_only():
    """The diagonal form: feature k's marginal is tau_k times its untempered variance
    whatever the other taus (the correlation kept), so a per-feature search is exact; one
    number is the same temperature for every feature (one feature: today's scalar)."""
    from phmm_pyro.infer.env_posterior import laplace_marginals

    lap = _pieces(n=1)[0][0]
    a = laplace_marginals(lap, [4.0, 9.0])
    b = laplace_marginals(lap, [4.0, 400.0])
    c = laplace_marginals(lap, [100.0, 9.0])
    assert a[0] == b[0] and a[1] == c[1]
    assert b[1][3] - b[1][2] > a[1][3] - a[1][2]
    assert laplace_marginals(lap, 25.0) == laplace_marginals(lap, [25.0, 25.0])
    for bad in ([1.0], [1.0, -2.0], [1.0, np.nan], [[1.0, 2.0]]):
        with pytest.raises(ValueError, match="temperature"):
            laplace_marginals(lap, bad)


def test_stored_calibration_per_feature_and_from_one_number():
    """EnvCalibration keeps feature -> tau; an older file's single number loads as that tau
    for every feature; a temperature for other features, or a bad value, is refused."""
    from phmm_pyro.infer.env_posterior import EnvCalibration

    cal = EnvCalibration({"box_size": 3.0, "mass": 40.0}, features=["box_size", "mass"])
    assert EnvCalibration.from_dict(cal.to_dict()) == cal
    np.testing.assert_array_equal(cal.temperatures(["mass", "box_size"]), [40.0, 3.0])
    old = EnvCalibration.from_dict({"temperature": 31.6, "features": ["box_size", "mass"]})
    assert old.temperature == {"box_size": 31.6, "mass": 31.6}
    for d, match in (({"temperature": {"box_size": 3.0}, "features": ["box_size", "mass"]},
                      "features"),
                     ({"temperature": {"box_size": 3.0, "mass": 0.0},
                       "features": ["box_size", "mass"]}, "temperature"),
                     ({"temperature": 3.0, "features": []}, "features"),
                     ({"features": ["mass"]}, "temperature")):
        with pytest.raises(ValueError, match=match):
            EnvCalibration.from_dict(d)
    with pytest.raises(ValueError, match="no temperature calibrated"):
        cal.temperatures(["height"])


def test_nuts_runs_at_the_largest_temperature():
    """A tempered likelihood is one scalar: with per-feature taus NUTS takes the largest
    (no feature narrower than calibrated)."""
    from phmm_pyro.system.uncertainty import nuts_temperature

    assert nuts_temperature([3.0, 40.0, 7.0]) == 40.0
    assert nuts_temperature([12.5]) == 12.5


def test_the_cli_prints_each_feature_with_its_temperature():
    from phmm_pyro.cli.describe import posterior_lines

    post = {"box_size": {"map": 2.0, "mean": 2.1, "low": 1.2, "high": 2.9},
            "mass": {"map": 1.0, "mean": 1.1, "low": 0.4, "high": 1.9},
            "_method": "laplace", "_level": 0.9,
            "_temperature": {"box_size": 12.0, "mass": 147.0}}
    lines = posterior_lines(post)
    assert lines[0] == "posterior:   laplace (90% intervals, likelihood temperature per feature)"
    assert lines[1] == "  box_size: MAP 2, mean 2.1, 90% interval [1.2, 2.9], temperature 12"
    assert lines[2] == "  mass: MAP 1, mean 1.1, 90% interval [0.4, 1.9], temperature 147"
    assert posterior_lines(None) == []


@pytest.mark.slow
def test_two_features_on_a_small_model_get_their_own_temperatures():
    """A small two-feature model (box size and mass): per-feature temperatures that differ,
    each feature's held-out coverage computed at its own temperature (and at least 90 %),
    and describe's intervals at those temperatures."""
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.data import make_navigation_dataset
    from phmm_pyro.infer.env_posterior import coverage
    from phmm_pyro.models import ConvergenceWarning
    from phmm_pyro.scenarios.navigation import with_mass
    from phmm_pyro.system.uncertainty import calibration_from_pieces, held_out_pieces

    prims = ("go behind the box left", "go to the left of the box")
    train = with_mass(make_navigation_dataset(seed=0, n_per_primitive=9, primitives=prims))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        system = MotionLanguageSystem.fit(
            train, n_states=4, dependency="gmm_groups", sharing="shared",
            phmm_kwargs=dict(parametrisation="effects", anchor=True, speed="pooled"))
    names = list(system.library.env_names)
    assert names == ["box_size", "mass"]
    pieces, truths, k = held_out_pieces(system, train, 3, 6, 0)
    cal = calibration_from_pieces(names, pieces, truths, k)
    tau = cal.temperatures(names)
    assert tau[0] != tau[1], tau
    for i, n in enumerate(names):
        own, _ = coverage(pieces, truths, tau[i])
        assert cal.coverage[n] == own[:, i].mean() >= 0.9
    lo = int(np.argmin(tau))
    _, w_own = coverage(pieces, truths, tau)
    _, w_max = coverage(pieces, truths, tau.max())
    assert w_max[:, lo].mean() > w_own[:, lo].mean()
    system.env_posterior = cal
    d = train.by_primitive(prims[0])[0]
    post = system.describe((d.t, d.pos), uncertainty=True).env_posterior
    assert post["_temperature"] == cal.temperature
