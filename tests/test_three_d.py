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
    """With the direction3d config (0.25 s smoothing, 5 % moving threshold, whole turns
    from 2 cm chords) and 1 mm noise, every demo decodes within 1 % of its path length of
    the recorded positions."""
    cfg = compose_config("train", ["features=direction3d"])
    enc = instantiate(cfg.features)
    # the encoder of test_3d_heading_branches_follow_the_chords
    assert (enc.smoothing, enc.moving_fraction, enc.branch_distance) == (0.25, 0.05, 0.02)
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


def _turns_off(mids):
    """Demos whose mid-demo heading is more than pi from their primitive's median."""
    return sum(int((np.abs(np.asarray(v) - np.median(v)) > np.pi).sum()) for v in mids.values())


def test_3d_heading_branches_follow_the_chords(reach):
    """direction3d's branch_distance: the slow start's noisy steps no longer leave demos a
    whole turn off (without it, some reach3d demos are), the headings change by whole
    turns only (decoding unchanged), and the mid-demo heading matches the path's own
    direction there (raw positions, relative to the first 3 cm), on its branch."""
    from dataclasses import replace

    from phmm_pyro.invariants import reference_heading

    enc = InvariantEncoder("heading", smoothing=0.25, moving_fraction=0.05,
                           branch_distance=0.02)  # conf/features/direction3d.yaml
    off = replace(enc, branch_distance=0.0)
    mids, mids_off = {}, {}
    for d in list(reach)[::2]:
        a, b = enc.encode(d.t, d.pos), off.encode(d.t, d.pos)
        m = len(d) // 2
        mids.setdefault(d.primitive, []).append(a.values[m, 1])
        mids_off.setdefault(d.primitive, []).append(b.values[m, 1])
        turns = (a.values[:, 1] - b.values[:, 1]) / (2 * np.pi)
        np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
        np.testing.assert_array_equal(a.values[:, [0, 2]], b.values[:, [0, 2]])
        np.testing.assert_allclose(enc.decode_values(a.t, a.values, a.start),
                                   off.decode_values(b.t, b.values, b.start), atol=1e-9)
        chord = d.pos[m + 5, :2] - d.pos[m - 5, :2]
        truth = np.angle(np.exp(1j * (np.arctan2(chord[1], chord[0])
                                      - reference_heading(d.pos[:, :2]))))
        assert abs(a.values[m, 1] - truth) < 0.3, d.demo_id
    assert _turns_off(mids_off) > 0 and _turns_off(mids) == 0


def test_heading_branches_remove_noise_turns_keep_real_ones():
    from phmm_pyro._smoothing import heading_branches

    e_ref = np.array([1.0, 0.0])
    # a straight line along x: a noise loop leaves psi one turn up from step 10 on
    line = np.stack([np.linspace(0, 1, 101), np.zeros(101)], 1)
    psi = np.zeros(100)
    psi[10:] += 2 * np.pi
    np.testing.assert_allclose(heading_branches(line, psi, e_ref, 0.02), 0.0, atol=1e-12)
    # a real turn of 3 pi (1.5 laps of a 0.1 m circle) keeps its whole turns
    ang = np.linspace(0, 3 * np.pi, 301)
    circle = 0.1 * np.stack([np.sin(ang), 1 - np.cos(ang)], 1)
    true_psi = ang[1:]
    np.testing.assert_allclose(heading_branches(circle, true_psi, e_ref, 0.02), true_psi)
    np.testing.assert_array_equal(heading_branches(circle, true_psi, e_ref, 0.0), true_psi)
    with pytest.raises(ValueError, match="branch_distance"):
        InvariantEncoder("heading", branch_distance=-1.0)
    state = InvariantEncoder("heading", branch_distance=0.02).state_dict()
    assert InvariantEncoder.from_state(*state).branch_distance == 0.02
    old = {k: v for k, v in state[1].items() if k != "branch_distance"}  # older model files
    assert InvariantEncoder.from_state({}, old).branch_distance == 0.0
