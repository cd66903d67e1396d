"""The invariant encoding's reference direction (``features.reference=demo|task``) and the
transfer to a primitive whose closest sibling is held out too (issue 21)."""

import warnings

import numpy as np
import pytest

from phmm_pyro.invariants import InvariantEncoder, reference_heading
from phmm_pyro.online.encoder import OnlineInvariantEncoder

EXACT = dict(smoothing=None, moving_fraction=0.0)


def onset_path(deviation=0.1, rate=100.0):
    """Along +y at 0.5 m/s, whose first 2 cm leave at ``deviation`` rad off +y."""
    t = np.arange(0, 3.0, 1 / rate)
    s = 0.5 * t
    phi = np.where(s < 0.02, np.pi / 2 + deviation, np.pi / 2)
    step = np.diff(s, prepend=0.0)
    xy = np.cumsum(step[:, None] * np.stack([np.cos(phi), np.sin(phi)], 1), 0)
    return t, xy


def test_task_reference_needs_a_heading_and_fits_the_mean_start_heading():
    t, xy = onset_path(0.0)
    with pytest.raises(ValueError, match="reference must be one of"):
        InvariantEncoder(reference="scene")
    with pytest.raises(ValueError, match="task_heading must be finite"):
        InvariantEncoder(reference="task", task_heading=float("nan"))
    with pytest.raises(ValueError, match="fit_reference"):
        InvariantEncoder(reference="task").encode(t, xy)
    rot = [np.pi / 2 - 0.2, np.pi / 2 + 0.1, np.pi / 2 + 0.4]  # start headings of 3 demos
    paths = []
    for a in rot:
        c, s = np.cos(a - np.pi / 2), np.sin(a - np.pi / 2)
        paths.append((t, xy @ np.array([[c, s], [-s, c]])))
    enc = InvariantEncoder(reference="task", **EXACT).fit_reference(paths)
    expected = [reference_heading(p) for _, p in paths]
    mean = np.arctan2(np.mean(np.sin(expected)), np.mean(np.cos(expected)))
    assert enc.task_heading == pytest.approx(mean, abs=1e-12)
    assert enc.task_heading == pytest.approx(np.pi / 2 + 0.1, abs=1e-3)
    # the per-demo encoder, or one with a heading, is returned unchanged
    assert InvariantEncoder().fit_reference(paths) == InvariantEncoder()
    fixed = InvariantEncoder(reference="task", task_heading=1.0)
    assert fixed.fit_reference(paths) is fixed


def test_task_reference_keeps_the_onset_deviation_where_it_is():
    """The per-demo reference turns the whole demo by its onset's deviation (the 3 cm
    displacement leaves 0.1 rad off); the task frame's heading is the true one."""
    t, xy = onset_path(0.1)
    demo = InvariantEncoder(**EXACT).encode(t, xy)
    task = InvariantEncoder(reference="task", task_heading=np.pi / 2, **EXACT).encode(t, xy)
    later = t > 1.0
    phi_demo = reference_heading(xy)
    assert phi_demo - np.pi / 2 > 0.03  # the reference itself is off
    np.testing.assert_allclose(demo.feature[later], np.pi / 2 - phi_demo, atol=1e-9)
    np.testing.assert_allclose(task.feature[later], 0.0, atol=1e-9)
    assert task.start[2] == np.pi / 2
    # both decode back to the demo from their own start (exact settings)
    enc = InvariantEncoder(reference="task", task_heading=np.pi / 2, **EXACT)
    np.testing.assert_allclose(enc.decode(t, task.speed, task.feature, task.start), xy,
                               atol=1e-9)


def test_reference_survives_the_encoder_state_and_the_config():
    enc = InvariantEncoder(reference="task", task_heading=1.25)
    arrays, meta = enc.state_dict()
    assert InvariantEncoder.from_state(arrays, meta) == enc
    with pytest.raises(ValueError, match="reference: expected a name"):
        InvariantEncoder.from_state({}, {**meta, "reference": 1.0})
    from hydra.utils import instantiate

    from phmm_pyro.cli import compose_config

    for over, want in (([], "demo"), (["features.reference=task"], "task")):
        cfg = compose_config("train", over)
        assert instantiate(cfg.features).reference == want


def test_online_encoder_with_a_fixed_reference():
    t, xy = onset_path(0.1)
    fixed = OnlineInvariantEncoder(reference_heading=np.pi / 2, moving_speed=0.01)
    own = OnlineInvariantEncoder(moving_speed=0.01)
    for ti, (x, y) in zip(t, xy, strict=True):
        f_fixed = fixed.update(ti, x, y)[1]
        f_own = own.update(ti, x, y)[1]
    assert abs(f_fixed) < 0.01  # heading +y measured from +y
    assert f_own < -0.03  # measured from the deviated onset
    fixed.reset()
    assert fixed.reference == np.pi / 2 and fixed.heading is None


def test_a_task_frame_model_file_keeps_its_heading(tmp_path):
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.data import make_navigation_dataset

    data = make_navigation_dataset(seed=0, n_per_primitive=4,
                                   primitives=("go straight", "turn left"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        system = MotionLanguageSystem.fit(data, features=InvariantEncoder(reference="task"),
                                          n_states=4, dependency="linear")
    enc = system.library.encoder
    assert enc.reference == "task" and abs(enc.task_heading - np.pi / 2) < 0.05
    loaded = MotionLanguageSystem.load(system.save(tmp_path / "m.safetensors"))
    assert loaded.library.encoder == enc
    a = system.generate("turn left", {"box_size": 2.0}).trajectory[["x", "y"]].to_numpy()
    b = loaded.generate("turn left", {"box_size": 2.0}).trajectory[["x", "y"]].to_numpy()
    np.testing.assert_allclose(a, b, atol=1e-12)


@pytest.mark.slow
def test_transfer_with_both_behind_primitives_held_out():
    """Neither ``go behind the box`` primitive in the shared fit: the held-out ones still
    take the adverbs (durations ordered) and the box (extent increasing) from the others."""
    from phmm_pyro.data import make_navigation_dataset
    from phmm_pyro.library import fit_library
    from phmm_pyro.models import ConvergenceWarning

    data = make_navigation_dataset(seed=0)
    held = ["go behind the box left", "go behind the box right"]
    enc = InvariantEncoder()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        lib = fit_library(data, features=enc, dependency="gmm_groups", holdout=held,
                          phmm_kwargs={"parametrisation": "effects", "anchor": True,
                                       "speed": "pooled", "kinds": list(enc.kinds(2))})
    for p in held:
        d = [lib.generate(p, lib.theta(f"{p} {a}".strip(), {"box_size": 2.0})[0]).duration
             for a in ("fast", "", "slow")]
        assert d[0] < d[1] < d[2], (p, d)
        thetas = np.stack([lib.theta(p, {"box_size": b})[0] for b in (1.0, 2.0, 3.0, 4.0)])
        ext = [np.abs(m.xy[:, 0]).max() for m in lib.generate_many(p, thetas)]
        assert np.all(np.diff(ext) > 0), (p, ext)
