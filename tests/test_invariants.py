import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from phmm_pyro.data import PRIMITIVES, ground_truth, make_navigation_dataset
from phmm_pyro.invariants import FEATURES, InvariantEncoder, decode, encode, reference_heading

LOSSLESS = {"smoothing": None, "moving_fraction": 0.0}


def adverb_of(demo):
    extra = demo.sentence[len(demo.primitive):].split()
    return extra[0] if extra else None


@pytest.mark.parametrize("features", FEATURES)
@pytest.mark.parametrize("primitive", PRIMITIVES)
@pytest.mark.parametrize("adverb", [None, "fast"])
def test_round_trip_clean_paths(primitive, features, adverb):
    t, xy = ground_truth(primitive, adverb, 2.0)
    z = encode(t, xy, features, **LOSSLESS)
    back = decode(z.t, z.speed, z.feature, features, z.start)
    assert np.abs(back - xy).max() < 1e-6


@settings(max_examples=30, deadline=None)
@given(
    x0=st.floats(-5, 5), y0=st.floats(-5, 5), phi=st.floats(-np.pi, np.pi),
    features=st.sampled_from(FEATURES),
)
def test_round_trip_is_rigid_motion_invariant(x0, y0, phi, features):
    t, xy = ground_truth("go behind the box left", "slow", 3.0)
    rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    moved = xy @ rot.T + [x0, y0]
    a = encode(t, xy, features)
    b = encode(t, moved, features)
    np.testing.assert_allclose(b.speed, a.speed, atol=1e-9)
    np.testing.assert_allclose(b.feature, a.feature, atol=1e-6)
    b = encode(t, moved, features, **LOSSLESS)
    back = decode(b.t, b.speed, b.feature, features, b.start)
    assert np.abs(back - moved).max() < 1e-6


@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("radius", [0.3, 1.0, 2.5])
def test_circle_curvature(radius, direction):
    t = np.linspace(0, 4, 801)
    ang = 0.5 * t  # constant speed
    xy = radius * np.stack([np.cos(ang), direction * np.sin(ang)], axis=1)
    for kw in (LOSSLESS, {}):
        z = encode(t, xy, "curvature", **kw)
        inner = z.feature[50:-50]
        np.testing.assert_allclose(inner, direction / radius, rtol=1e-3)
    rate = encode(t, xy, "angular_rate", **LOSSLESS).feature[10:-10]
    np.testing.assert_allclose(rate, direction * 0.5, rtol=1e-3)


def test_at_rest_everywhere_gives_finite_zero_features():
    t = np.linspace(0, 2, 101)
    xy = np.tile([0.3, -0.2], (101, 1))
    for features in FEATURES:
        z = encode(t, xy, features)
        assert np.all(np.isfinite(z.feature)) and np.abs(z.speed).max() < 1e-12
        assert np.all(z.feature == 0) and z.start[2] == 0
        np.testing.assert_allclose(decode(z.t, z.speed, z.feature, features, z.start), xy,
                                   atol=1e-12)


def test_at_rest_at_both_ends_no_nan():
    t, xy = ground_truth("turn right", None, 1.0)
    pad = 40
    t = np.concatenate([t, t[-1] + (np.arange(1, pad + 1) / 50)])
    t = np.concatenate([np.arange(pad) / 50, t + pad / 50])
    xy = np.concatenate([np.repeat(xy[:1], pad, 0), xy, np.repeat(xy[-1:], pad, 0)])
    for features in FEATURES:
        for kw in (LOSSLESS, {}):
            z = encode(t, xy, features, **kw)
            assert np.all(np.isfinite(z.feature)) and np.all(np.isfinite(z.speed))
            back = decode(z.t, z.speed, z.feature, features, z.start)
            assert np.all(np.isfinite(back))


@pytest.fixture(scope="module")
def noisy():
    return make_navigation_dataset(seed=7, n_per_primitive=9)


def test_noisy_demos_no_spikes_at_start_or_end(noisy):
    """No curvature spike of state size and no heading jump near rest (DESIGN.md section 4).

    Bounds: curvature within the first and last 10% of samples stays below 3x the clean
    path's peak curvature + 1.5 rad/m (the demos' smooth lateral deviations curve by up to
    ~1 rad/m; the spikes seen in the prototype were 36-67 rad/m); the relative heading within the first 10% stays
    within 0.15 rad of 0, and the final heading within 0.15 rad of the direction of the
    demo's own last 3 cm.
    """
    curv, head = InvariantEncoder("curvature"), InvariantEncoder("heading")
    for d in noisy:
        gt_t, gt_xy = ground_truth(d.primitive, adverb_of(d), d.env["box_size"])
        kmax = np.abs(encode(gt_t, gt_xy, "curvature", **LOSSLESS).feature).max()
        n = len(d) // 10
        k = curv.encode(d.t, d.xy).feature
        assert np.abs(k[:n]).max() < 3 * kmax + 1.5, d.demo_id
        assert np.abs(k[-n:]).max() < 3 * kmax + 1.5, d.demo_id
        z = head.encode(d.t, d.xy)
        assert np.abs(z.feature[:n]).max() < 0.15, d.demo_id
        j = np.flatnonzero(np.linalg.norm(d.xy - d.xy[-1], axis=1) >= 0.03)[-1]
        end = d.xy[-1] - d.xy[j]
        final = np.arctan2(end[1], end[0]) - z.start[2]
        assert abs(np.angle(np.exp(1j * (z.feature[-1] - final)))) < 0.15, d.demo_id


@pytest.mark.parametrize("features", FEATURES)
def test_noisy_reconstruction_tolerance(noisy, features):
    """Encode -> decode of a noisy demo (0.5 mm noise, default smoothing) stays within 1 % of
    the path length, and within 3 cm, of the recorded positions everywhere."""
    enc = InvariantEncoder(features)
    for d in noisy:
        z = enc.encode(d.t, d.xy)
        back = enc.decode(z.t, z.speed, z.feature, z.start)
        length = np.linalg.norm(np.diff(d.xy, axis=0), axis=1).sum()
        err = np.linalg.norm(back - d.xy, axis=1).max()
        assert err < 0.01 * length and err < 0.03, (d.demo_id, err)


def test_reference_heading_ignores_onset_noise(rng):
    t, xy = ground_truth("go straight", None, 1.0)
    noisy = xy + 0.0005 * rng.standard_normal(xy.shape)
    # Heading +y; the first tangent at rest is noise, the first 3 cm are not.
    first = noisy[1] - noisy[0]
    assert abs(reference_heading(noisy) - np.pi / 2) < 0.05
    assert abs(np.arctan2(first[1], first[0]) - np.pi / 2) > 0.05


def test_bad_input():
    with pytest.raises(ValueError, match="unknown invariant feature"):
        InvariantEncoder("torsion")
    with pytest.raises(ValueError, match="strictly increasing"):
        encode([0, 1, 1], np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"shape \(3, 2\) or \(3, 3\)"):
        encode([0, 1, 2], np.zeros((3, 4)))
    with pytest.raises(ValueError, match="3-D motions are encoded with features=heading"):
        encode([0, 1, 2], np.zeros((3, 3)), "curvature")
    with pytest.raises(ValueError, match="finite"):
        decode([0, 1], [1, np.nan], [0, 0])
