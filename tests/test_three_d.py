"""3-D motions end to end: the z column, the 3-D invariant encoding (speed, heading and
elevation in the start frame), task-space positions as features, and the 3-D reaching
scenario through training, generation, description and cross-validation."""

import json
import subprocess
import sys
import warnings

import numpy as np
import pandas as pd
import pytest
from hydra.utils import instantiate

from phmm_pyro import MotionLanguageSystem
from phmm_pyro.cli import compose_config
from phmm_pyro.data import (
    Demonstration,
    DemonstrationSet,
    load_demonstrations,
    save_demonstrations,
)
from phmm_pyro.invariants import InvariantEncoder, PositionEncoder
from phmm_pyro.models import ConvergenceWarning
from phmm_pyro.scenarios.reach3d import REACH_PRIMITIVES, make_reach_dataset

LOSSLESS = {"smoothing": None, "moving_fraction": 0.0}


@pytest.fixture(scope="module")
def reach():
    return make_reach_dataset(seed=0, n_per_primitive=12)


def _yaw(pos, angle, offset):
    c, s = np.cos(angle), np.sin(angle)
    return pos @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + offset


def test_file_format_z_column_round_trip(tmp_path, reach):
    assert reach.dim == 3 and reach.env_names == ("height",)
    for suffix in ("csv", "parquet"):
        path = save_demonstrations(reach, tmp_path / f"r.{suffix}")
        frame = pd.read_csv(path) if suffix == "csv" else pd.read_parquet(path)
        assert {"x", "y", "z", "env_height"} <= set(frame.columns)
        back = load_demonstrations(path)
        assert back.dim == 3
        for a, b in zip(reach, back, strict=True):
            np.testing.assert_array_equal(a.pos, b.pos)


def test_z_column_must_be_numbers(tmp_path, reach):
    frame = reach.to_frame()
    frame.loc[5, "z"] = np.inf
    with pytest.raises(ValueError, match="column 'z'"):
        DemonstrationSet.from_frame(frame)
    t = np.linspace(0, 1, 5)
    with pytest.raises(ValueError, match="3-D positions among 2-D"):
        DemonstrationSet([Demonstration("a", "s", "p", t, np.zeros((5, 2))),
                          Demonstration("b", "s", "p", t, np.zeros((5, 3)))])


def test_3d_heading_round_trip_exact_without_smoothing(reach):
    enc = InvariantEncoder("heading", **LOSSLESS)
    for d in reach:
        z = enc.encode(d.t, d.pos)
        assert z.values.shape == (len(d), 3) and z.start.shape == (4,)
        np.testing.assert_allclose(enc.decode_values(z.t, z.values, z.start), d.pos,
                                   atol=1e-9)


def test_3d_heading_round_trip_within_one_percent_of_path_length(reach):
    """With the direction3d config (0.25 s smoothing, 5 % moving threshold) and 1 mm noise,
    every demo decodes within 1 % of its path length of the recorded positions."""
    cfg = compose_config("train", ["features=direction3d"])
    enc = instantiate(cfg.features)
    worst = 0.0
    for d in reach:
        z = enc.encode(d.t, d.pos)
        back = enc.decode_values(z.t, z.values, z.start)
        length = np.linalg.norm(np.diff(d.pos, axis=0), axis=1).sum()
        worst = max(worst, np.linalg.norm(back - d.pos, axis=1).max() / length)
    print(f"3-D heading round trip: worst max error {100 * worst:.2f} % of path length")
    assert worst < 0.01


def test_3d_features_invariant_to_yaw_and_translation(reach):
    enc = InvariantEncoder("heading", **LOSSLESS)
    d = reach[3]
    a = enc.encode(d.t, d.pos)
    b = enc.encode(d.t, _yaw(d.pos, 1.1, np.array([0.3, -2.0, 0.5])))
    np.testing.assert_allclose(a.values, b.values, atol=1e-9)
    assert np.angle(np.exp(1j * (b.start[3] - a.start[3] - 1.1))) == pytest.approx(0, abs=1e-9)


def test_vertical_motion_is_finite():
    t = np.linspace(0, 2, 101)
    pos = np.zeros((101, 3))
    pos[:, 2] = 0.3 * t
    z = InvariantEncoder("heading", **LOSSLESS).encode(t, pos)
    assert np.isfinite(z.values).all()
    np.testing.assert_allclose(z.values[:-1, 2], np.pi / 2)
    back = InvariantEncoder("heading").decode_values(z.t, z.values, z.start)
    np.testing.assert_allclose(back, pos, atol=1e-9)


def test_position_encoder_identity_any_dimension(rng):
    t = np.linspace(0, 1, 30)
    for dim in (2, 3):
        pos = rng.standard_normal((30, dim)).cumsum(0)
        z = PositionEncoder().encode(t, pos)
        assert z.names == ("x", "y", "z")[:dim]
        np.testing.assert_array_equal(PositionEncoder().decode_values(t, z.values, z.start), pos)


def _fit(data, features):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return MotionLanguageSystem.fit(data, features=features, n_states=5,
                                        dependency="linear", sharing="per_primitive",
                                        thmm_kwargs={"max_iter": 30})


@pytest.mark.parametrize("features", ["position", "direction3d"])
def test_3d_train_generate_describe_save_load(reach, features, tmp_path):
    enc = instantiate(compose_config("train", [f"features={features}"]).features)
    system = _fit(reach, enc)
    assert system.library.dim == 3
    r = system.generate("reach over the obstacle slow", {"height": 0.3})
    assert r.primitive == "reach over the obstacle"
    assert list(r.trajectory.columns[:5]) == ["t", "x", "y", "z", "speed"]
    z = r.trajectory["z"].to_numpy()
    # lifts over the obstacle: the top of the path is above the obstacle (0.3 m), and
    # higher than for a low obstacle
    low = system.generate("reach over the obstacle slow", {"height": 0.1}).trajectory["z"]
    assert z.max() - z[0] > 0.25 and z.max() > low.max() + 0.05
    d = system.describe(r.trajectory, env={"height": 0.3})
    assert d.primitive == "reach over the obstacle"
    est = system.describe(r.trajectory)
    assert est.primitive == "reach over the obstacle" and "height" in est.env
    system.save(tmp_path / "m.safetensors")
    back = MotionLanguageSystem.load(tmp_path / "m.safetensors")
    pd.testing.assert_frame_equal(
        back.generate("reach up fast", {"height": 0.2}).trajectory,
        system.generate("reach up fast", {"height": 0.2}).trajectory)
    with pytest.raises(ValueError, match=r"missing column\(s\) \['z'\]"):
        system.describe(r.trajectory.drop(columns="z"))


def test_3d_cross_validation_both_encodings():
    from phmm_pyro.evaluation import CV_METRICS, cross_validate

    data = make_reach_dataset(seed=2, n_per_primitive=6)
    out = {}
    for features in ("position", "direction3d"):
        enc = instantiate(compose_config("train", [f"features={features}"]).features)
        cv = cross_validate(data, lambda ds, enc=enc: _fit(ds, enc), n_folds=3)
        assert set(CV_METRICS) <= set(cv.overall)
        assert set(cv.per_primitive) == set(REACH_PRIMITIVES)
        assert len(cv.table) == len(data)
        out[features] = cv.overall
        assert cv.overall["sentence_recognition_pct"] == 100.0
        assert cv.overall["position_error_pct"] < 15.0
    print({k: {m: round(v, 2) for m, v in o.items()} for k, o in out.items()})


def test_3d_scenario_through_the_command_line(tmp_path):
    run = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "phmm_pyro.cli.train", "data=reach3d",
         "data.n_per_primitive=6", "n_states=4", "thmm.max_iter=15", "cv_folds=2",
         "features=direction3d", "dependency=linear", f"hydra.run.dir={run}"],
        cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["dim"] == 3 and metrics["cross_validation"]["n_folds"] == 2
    proc = subprocess.run(
        [sys.executable, "-m", "phmm_pyro.cli.generate", f"model_path={run / 'model.safetensors'}",
         "query='reach up fast'", "env.height=0.2", f"out={tmp_path / 't.csv'}"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert list(pd.read_csv(tmp_path / "t.csv").columns) == ["t", "x", "y", "z", "speed"]
