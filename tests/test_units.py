"""Units do not matter: the same demonstrations in millimetres, metres or kilometres (and in
milliseconds or seconds) give the same motions, descriptions and recognitions up to the
scale (issue 20, "Results depend on the units")."""

from __future__ import annotations

import hashlib
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from phmm_pyro.data import Demonstration, DemonstrationSet, make_navigation_dataset
from phmm_pyro.data.navigation import box_obstacles
from phmm_pyro.errors import DataError, ModelFileError
from phmm_pyro.online import OnlineRecognizer, recognize_trajectory
from phmm_pyro.system import MotionLanguageSystem
from phmm_pyro.system.units import Units, prefix_step

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
QUERIES = [("go straight", 2.0), ("turn left fast", 1.0), ("go behind the box left slow", 3.0),
           ("go to the right of the box", 2.5), ("turn right slow", 1.5)]
#: (length, time) factors the navigation demonstrations are multiplied by
SCALES = [(1e-6, 1e3), (1e6, 1e-12)]


def scaled(data, length, time):
    return DemonstrationSet([Demonstration(d.demo_id, d.sentence, d.primitive, d.t * time,
                                           d.pos * length, d.env) for d in data])


def scaled_obstacles(length):
    def obstacles(env):
        return [tuple(v * length for v in b) for b in box_obstacles(env)]
    return obstacles


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b)))


@pytest.fixture(scope="module")
def base_data():
    return make_navigation_dataset(seed=0, n_per_primitive=6)


@pytest.fixture(scope="module")
def systems(base_data):
    """The same small model trained at scale 1 and at each of :data:`SCALES`."""
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for L, T in [(1.0, 1.0), *SCALES]:
            out[L, T] = MotionLanguageSystem.fit(scaled(base_data, L, T),
                                                 thmm_kwargs={"max_iter": 5},
                                                 obstacles=scaled_obstacles(L))
    return out


def test_prefix_step_brings_the_median_into_the_working_range():
    # the shipped scenarios' medians (LASA 0.09 m, reaches 0.58 m, navigation 2.1 m, 2-5 s)
    for v in (0.01, 0.092, 0.58, 2.1, 4.5, 9.999):
        assert prefix_step(v, "x") == 1.0
    assert prefix_step(10.0, "x") == 1e3 and prefix_step(0.00999, "x") == 1e-3
    assert prefix_step(2.1e-6, "x") == 1e-6 and prefix_step(2.1e6, "x") == 1e6
    for k in range(-6, 7):  # x 1000**k: the step is 1000**k, the rest the same
        for v in (0.01, 0.5, 9.9):
            assert prefix_step(v * 1000.0 ** k, "x") == pytest.approx(1000.0 ** k, rel=1e-12)
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(DataError, match="median length"):
            prefix_step(bad, "length")


def test_units_record_checks_and_scales():
    u = Units(1e3, 1e-3)
    assert u.scale("x") == 1e3 and u.scale("t") == 1e-3 and u.scale("speed") == 1e6
    assert u.scale("curvature") == 1e-3 and u.scale("heading") == 1.0
    assert Units.from_state(None) == Units() and Units().identity
    assert Units.from_state(u.state()) == u
    for bad in ({"length": 0.0, "time": 1.0}, {"length": 1.0, "time": float("nan")},
                {"length": 1.0}, {"length": "1", "time": 1.0}, [1.0, 1.0]):
        with pytest.raises(ValueError, match="units"):
            Units.from_state(bad)


def test_shipped_scenarios_are_used_as_they_are(base_data, systems):
    """Medians in the working range: scales 1, the data reach the models unchanged."""
    from phmm_pyro.scenarios.reach3d import make_reach_dataset

    assert Units.of(base_data) == Units()
    assert Units.of(make_reach_dataset(seed=0, n_per_primitive=4)) == Units()
    assert systems[1.0, 1.0].units == Units()
    for (L, T), s in systems.items():
        assert s.units == Units(prefix_step(L, "l"), prefix_step(T, "t"))


@pytest.mark.parametrize("scale", SCALES)
def test_scaled_demonstrations_generate_the_same_motions(systems, scale):
    L, T = scale
    base, other = systems[1.0, 1.0], systems[scale]
    for query, box in QUERIES:
        a = base.generate(query, {"box_size": box})
        b = other.generate(query, {"box_size": box})
        assert b.primitive == a.primitive and b.positions.shape == a.positions.shape
        assert rel(b.positions / L, a.positions) < 1e-6
        assert rel(b.columns["t"] / T, a.columns["t"]) < 1e-6
        assert rel(b.columns["speed"] * T / L, a.columns["speed"]) < 1e-6
        assert rel(b.columns["curvature"] * L, a.columns["curvature"]) < 1e-6
        assert abs(b.duration / T - a.duration) < 1e-6 * a.duration
        assert len(b.warnings) == len(a.warnings)
    # the stored demonstrations and their statistics come back in the user's units
    prim = "go straight"
    sa, sb = base.demo_statistics(prim), other.demo_statistics(prim)
    assert rel(np.array(sb["path_length"]) / L, sa["path_length"]) < 1e-9
    assert rel(np.array(sb["duration"]) / T, sa["duration"]) < 1e-9
    assert rel(sb["peak_speed"] * T / L, sa["peak_speed"]) < 1e-9
    assert rel(other.demo_paths(prim)[0][1] / L, base.demo_paths(prim)[0][1]) < 1e-9


@pytest.mark.parametrize("scale", SCALES)
def test_describe_and_recognize_agree_on_scaled_inputs(base_data, systems, scale):
    L, T = scale
    base, other = systems[1.0, 1.0], systems[scale]
    for d in list(base_data)[::9]:
        a = base.describe((d.t, d.pos), env=d.env)
        b = other.describe((d.t * T, d.pos * L), env=d.env)
        assert (b.primitive, b.sentence) == (a.primitive, a.sentence)
        np.testing.assert_allclose([b.probabilities[p] for p in base.primitives],
                                   [a.probabilities[p] for p in base.primitives], atol=1e-6)
        u = base.describe((d.t, d.pos))  # the box estimated: the same estimate
        v = other.describe((d.t * T, d.pos * L))
        # The same maximum: the log-likelihoods to 1e-10 (the scaled inputs, 1e-12 s is not
        # exact in binary, already move it by ~1e-12 relative; L-BFGS-B stops at a relative
        # decrease below 1e-12); where the likelihood is flat about the maximum (one demo
        # here: 8e-11 nats, 45 ulp, over 2e-6 of box size) that leaves the arg max to ~1e-5,
        # and the two runs stop at either end of it.
        assert v.log_likelihood == pytest.approx(u.log_likelihood, rel=1e-10)
        assert v.env == pytest.approx(u.env, rel=1e-5)
    d = base_data.by_primitive("turn left")[0]
    ra = recognize_trajectory(OnlineRecognizer(base, env=d.env), d.t, d.pos)
    rb = recognize_trajectory(OnlineRecognizer(other, env=d.env), d.t * T, d.pos * L)
    assert list(rb["best"]) == list(ra["best"])
    probs = [c for c in ra.columns if c.startswith("p[")]
    np.testing.assert_allclose(rb[probs].to_numpy(), ra[probs].to_numpy(), atol=1e-6)
    assert rel(rb["t"] / T, ra["t"]) < 1e-9 and rel(rb["duration"] / T, ra["duration"]) < 1e-6


def test_held_out_metrics_do_not_depend_on_the_units(base_data, systems):
    """Cross-validation's per-demo metrics: the same, the end-point error in the data's unit."""
    from phmm_pyro.evaluation import held_out_metrics

    L, T = SCALES[0]
    for d in list(base_data)[::13]:
        a = held_out_metrics(systems[1.0, 1.0], d)
        b = held_out_metrics(systems[L, T], Demonstration(d.demo_id, d.sentence, d.primitive,
                                                          d.t * T, d.pos * L, d.env))
        assert b["endpoint_error"] / L == pytest.approx(a["endpoint_error"], rel=1e-6)
        for k in ("position_error_pct", "duration_error_pct", "log_likelihood_per_sample",
                  "motion_recognition_pct", "sentence_recognition_pct"):
            assert b[k] == pytest.approx(a[k], rel=1e-6, abs=1e-9), k


def test_obstacles_are_cleared_in_the_user_units(systems):
    """A path pushed clear of the box moves by the same amount up to the scale."""
    L, T = SCALES[1]
    base, other = systems[1.0, 1.0], systems[L, T]
    box = [(-0.05, 1.0, 0.35, 1.4)]
    a = base.generate("go straight", {"box_size": 2.0}, obstacles=box)
    b = other.generate("go straight", {"box_size": 2.0},
                       obstacles=[tuple(v * L for v in box[0])])
    assert any("path moved" in w for w in a.warnings)
    assert rel(b.positions / L, a.positions) < 1e-6


def test_units_round_trip_through_the_model_file(systems, tmp_path):
    scale = SCALES[0]
    s = systems[scale]
    path = s.save(tmp_path / "m.safetensors")
    back = MotionLanguageSystem.load(path)
    assert back.units == s.units
    q, box = QUERIES[2]
    np.testing.assert_array_equal(back.generate(q, {"box_size": box}).positions,
                                  s.generate(q, {"box_size": box}).positions)
    for bad in ({"length": -1.0, "time": 1.0}, {"length": 1.0, "time": 1e400}, "m"):
        edited = tmp_path / "edited.safetensors"
        rewrite_meta(path, edited, lambda m, bad=bad: m.__setitem__("units", bad))
        with pytest.raises(ModelFileError, match="units"):
            MotionLanguageSystem.load(edited)
    older = tmp_path / "older.safetensors"  # a file written before units: scale 1
    rewrite_meta(systems[1.0, 1.0].save(tmp_path / "one.safetensors"), older,
                 lambda m: m.pop("units"))
    assert MotionLanguageSystem.load(older).units == Units()


def rewrite_meta(src, dst, edit):
    """``src`` with its metadata edited and every digest recomputed."""
    from safetensors import safe_open
    from safetensors.numpy import save

    with safe_open(str(src), framework="numpy") as fh:
        header = dict(fh.metadata())
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    meta = json.loads(header["meta"])
    edit(meta)
    text = json.dumps(meta)
    header.update(meta=text, meta_sha256=hashlib.sha256(text.encode()).hexdigest())
    dst.write_bytes(save(tensors, metadata=header))


@pytest.mark.slow
def test_default_model_is_scale_invariant(monkeypatch):
    """The must-show: the default model trained on the navigation demonstrations x 1e-6 ..
    1e6 generates the same motions after unscaling, to 1e-6 relative."""
    monkeypatch.syspath_prepend(str(BENCH))
    import bench_units

    table = bench_units.scale_table([1e-6, 1e-3, 1.0, 1e3, 1e6], time_too=False)
    assert (table["max_rel_error"] < 1e-6).all(), table
    assert (table["same_primitives"]).all()
    del sys.modules["bench_units"]
