"""The ``effects`` layout's geometric path (``path="geometric"``): the duration follows the
path length that a lateral-slope gain implies (issue 21, the new primitive at box 5)."""

import numpy as np
import pytest
import torch

from phmm_pyro.data.navigation import ground_truth
from phmm_pyro.invariants import InvariantEncoder
from phmm_pyro.models import TimeBasedHMM
from phmm_pyro.parametrisation import make_layout
from phmm_pyro.parametrisation.effects import EffectsLayout

DETOUR = "go behind the box left"


def _seq(enc, primitive, box, adverb=None):
    t, xy = ground_truth(primitive, adverb, box)
    return np.column_stack([t, enc.encode(t, xy).values])


@pytest.fixture(scope="module")
def trained():
    """A tHMM of the noise-free detour at box 2 and the detour at box 1, 2, 3, 5."""
    enc = InvariantEncoder("heading")
    seqs = [_seq(enc, DETOUR, b) for b in (1.0, 2.0, 3.0, 5.0)]
    thmm = TimeBasedHMM(n_states=6, time_axis="phase").fit(seqs[1:2])
    return thmm, seqs, _layouts(thmm)


def _layouts(thmm, floor=0.03):
    return {p: make_layout(thmm.params_, parametrisation="effects", signed_floor=floor,
                           path=p, thmm=thmm) for p in ("geometric", "free")}


def test_the_geometry_explains_a_wider_detours_duration(trained):
    """At one speed, a detour's duration grows with its length, convex in its width: the
    free layout's first coordinate is the log duration ratio (-5 % at box 1, +26 % at box
    5), the geometric one what the slope gain's path length leaves of it (~0)."""
    thmm, seqs, lay = trained
    geo = lay["geometric"].encode(None, thmm.params_, thmm=thmm, sequences=seqs).numpy()
    free = lay["free"].encode(None, thmm.params_, thmm=thmm, sequences=seqs).numpy()
    np.testing.assert_array_equal(geo[:, 1:], free[:, 1:])  # speed and gains unchanged
    rel_free, rel_geo = free[:, 0] - free[1, 0], geo[:, 0] - geo[1, 0]  # against box 2's
    assert rel_free[0] < -0.04 and rel_free[3] > 0.2, rel_free
    assert np.abs(rel_geo).max() < 0.02, rel_geo
    # the gain is the detour's width over the trained one's
    np.testing.assert_allclose(1 + geo[:, 2], [0.5, 1.0, 1.5, 2.5], rtol=0.05)
    # L(c): L(1) = 1; box 5's path over box 2's
    c = np.array([1.0, 2.5])
    ratio = np.exp(lay["geometric"].log_path_ratio(c))
    assert ratio[0] == pytest.approx(1.0, abs=1e-12)
    t2, t5 = (ground_truth(DETOUR, None, b)[0][-1] for b in (2.0, 5.0))
    assert ratio[1] == pytest.approx(t5 / t2, rel=0.01)
    torch.testing.assert_close(lay["geometric"].log_path_ratio(torch.as_tensor(c)),
                               torch.as_tensor(np.log(ratio)))


def test_geometric_decode_round_trips_the_duration_and_is_the_trained_model_at_zero(trained):
    thmm, seqs, layouts = trained
    bar = thmm.params_
    lay, free = layouts["geometric"], layouts["free"]
    f = lay.encode(None, bar, thmm=thmm, sequences=seqs)
    log_dur, means, covs = lay.decode(f, bar)
    free_log_dur, free_means, _ = free.decode(free.encode(None, bar, thmm=thmm,
                                                          sequences=seqs), bar)
    torch.testing.assert_close(log_dur, free_log_dur)  # the same demo models
    torch.testing.assert_close(means, free_means)
    T_bar = thmm.generate()[0][-1]
    T = np.array([s[-1, 0] for s in seqs])
    np.testing.assert_allclose(f[:, 0].numpy() + lay.log_path_ratio(1 + f[:, 2].numpy()),
                               np.log(T / T_bar), atol=1e-12)
    zero = lay.decode(torch.zeros(1, lay.size, dtype=bar.means.dtype), bar)
    torch.testing.assert_close(zero[1][0], bar.means, rtol=0, atol=1e-15)
    torch.testing.assert_close(zero[2][0], bar.covs, rtol=0, atol=1e-15)


def test_path_option_is_checked_and_auto_follows_the_features(trained):
    thmm, _, _ = trained
    bar = thmm.params_
    assert make_layout(bar, parametrisation="effects", path="auto", thmm=thmm).path == \
        "geometric"
    assert make_layout(bar, parametrisation="effects", signed_gain="scale", path="auto",
                       thmm=thmm).path == "free"
    assert make_layout(bar, parametrisation="effects").path == "free"  # the default
    assert make_layout(bar, parametrisation="effects", path="auto").path == "free"  # no thmm
    with pytest.raises(ValueError, match="trained profile"):
        EffectsLayout(bar, path="geometric")
    with pytest.raises(ValueError, match="one speed and one angle"):
        EffectsLayout(bar, kinds=("speed", "signed"), path="geometric", profile=(0, 0))
    with pytest.raises(ValueError, match="path must be one of"):
        EffectsLayout(bar, path="straight")


def test_the_model_file_keeps_the_path_and_older_files_read_as_free(trained):
    from phmm_pyro.models.phmm import ParametricHMM
    from phmm_pyro.models.phmm_state import phmm_from_state, phmm_state_dict

    thmm, seqs, _ = trained
    theta = np.array([[1.0], [2.0], [3.0], [5.0]])
    p = ParametricHMM(thmm, parametrisation="effects", signed_floor=0.03,
                      path="geometric").fit(seqs, theta)
    assert p.path == "geometric"
    # auto: geometric only with the pooled speed (model=generalized's); with the
    # dependency's own speed, free
    assert ParametricHMM(thmm, parametrisation="effects", signed_floor=0.03).path == "free"
    assert ParametricHMM(thmm, parametrisation="state").path == "free"
    with pytest.raises(ValueError, match="path must be one of"):
        ParametricHMM(thmm, parametrisation="state", path="geometric")
    arrays, meta = phmm_state_dict(p)
    assert meta["path"] == "geometric"
    q = phmm_from_state(ParametricHMM, arrays, meta)
    q.set_dependency(p.dependency)
    a, b = p.parameters(np.array([[4.0]])), q.parameters(np.array([[4.0]]))
    for x, y in zip(a.params, b.params, strict=True):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    old = phmm_from_state(ParametricHMM, arrays, {k: v for k, v in meta.items()
                                                  if k != "path"})
    assert old.path == "free" and old.layout.names()[0] == "log_duration_ratio"


@pytest.mark.parametrize("overrides", [["phmm.path=bogus"],
                                       ["phmm.path=geometric", "features=position"],
                                       ["phmm.path=geometric", "parametrisation=state"]])
def test_an_impossible_path_is_refused_when_the_config_is_composed(overrides):
    """One ConfigError naming phmm.path, before anything is fitted."""
    from hydra.utils import instantiate

    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.train import _phmm_kwargs
    from phmm_pyro.errors import ConfigError

    cfg = compose_config("train", overrides)
    with pytest.raises(ConfigError, match="phmm.path="):
        _phmm_kwargs(cfg, instantiate(cfg.features), dim=2)

