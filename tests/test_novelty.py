"""The novelty flag (issue 20): describe, online recognition and generate say when a motion
or a query is unlike everything taught; held-out demonstrations are not flagged; the
calibration round-trips through the model file; ``strict`` refuses; the command line warns."""

import json

import numpy as np
import pandas as pd
import pytest

from phmm_pyro.errors import ModelFileError, QueryError


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small navigation system, saved and loaded back (what every command reads)."""
    import warnings

    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.data import make_navigation_dataset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fitted = MotionLanguageSystem.fit(make_navigation_dataset(seed=0, n_per_primitive=6),
                                          n_states=5)
    path = fitted.save(tmp_path_factory.mktemp("novelty") / "model.safetensors")
    return fitted, MotionLanguageSystem.load(path), path


@pytest.fixture(scope="module")
def heldout():
    from phmm_pyro.data import make_navigation_dataset

    return list(make_navigation_dataset(seed=1, n_per_primitive=1))


def _novel_cases(d, rng):
    start = d.pos[0]
    dt = float(np.median(np.diff(d.t)))
    ts = np.arange(0.0, 10 * d.t[-1], dt)
    return {  # case -> (t, positions, the reason expected first among the reasons)
        "stationary": (d.t, start + 5e-4 * rng.normal(size=d.pos.shape), "per-sample"),
        "far away": (d.t, d.pos + 100.0, "position"),
        "stretched x10": (ts, np.column_stack([np.interp(ts / 10, d.t, d.pos[:, j])
                                               for j in range(2)]), "duration"),
        "scaled x10": (d.t, start + 10 * (d.pos - start), "peak"),
        "mirrored": (d.t, start + (d.pos - start) * [1.0, -1.0], "position"),
    }


def test_heldout_demonstrations_are_not_flagged(trained, heldout):
    system = trained[1]
    flagged = [(d.demo_id, system.describe((d.t, d.pos), env=d.env).novelty)
               for d in heldout]
    assert [f for f in flagged if f[1]] == []


def test_untaught_motions_are_flagged_with_their_reason(trained, heldout):
    system = trained[1]
    rng = np.random.default_rng(0)
    for d in heldout[::4]:  # go straight, go to the right of the box
        for case, (t, pos, reason) in _novel_cases(d, rng).items():
            res = system.describe((t, pos), env=d.env)
            assert res.novel, (case, d.demo_id)
            assert any(r.startswith(reason) for r in res.novelty), (case, res.novelty)


def test_mirrored_left_right_is_a_taught_motion(trained, heldout):
    """x -> -x turns a left primitive into its right twin: taught, so not novel."""
    system = trained[1]
    d = next(d for d in heldout if d.primitive == "turn left")
    res = system.describe((d.t, d.pos * [-1.0, 1.0]), env=d.env)
    assert res.primitive == "turn right" and not res.novel


def test_the_rule(trained):
    """Each check of :meth:`NoveltyModel.check` on its own, against the stored numbers."""
    nov = trained[1].novelty
    prim = next(iter(nov.thresholds))
    t = np.linspace(0, np.mean(nov.ranges["duration"]), 100)
    length = np.mean(nov.ranges["extent"])
    pos = np.column_stack([np.zeros(100), np.linspace(0, length, 100)])
    speed = np.full(100, np.mean(nov.ranges["peak_speed"]))
    thr = nov.thresholds[prim]
    assert nov.check(t, pos, speed, prim, thr + 0.01, 1.0) == ()
    low = nov.check(t, pos, speed, prim, thr - 0.01, 1.0)
    assert len(low) == 1 and low[0].startswith("per-sample log-likelihood")
    spread = nov.check(t, pos, speed, prim, thr + 0.01, nov.min_probability - 0.01)
    assert len(spread) == 1 and "spread" in spread[0]
    hi = nov.ranges["duration"][1] * nov.factor
    assert nov.check(t * (hi + 0.1) / t[-1], pos, speed)[0].startswith("duration")
    assert nov.check(t * (hi - 0.1) / t[-1], pos, speed) == ()
    assert nov.check(t, pos, 3 * nov.ranges["peak_speed"][1] * np.ones(100))[0].startswith(
        "peak speed")


def test_calibration_holds_what_the_held_out_folds_reached(trained):
    nov = trained[0].novelty
    assert nov.calibrated and sorted(nov.thresholds) == sorted(trained[0].primitives)
    for p, (q, med) in nov.heldout.items():
        assert nov.thresholds[p] == pytest.approx(q - 0.5 * (med - q))
        assert nov.thresholds[p] <= q <= med


def test_round_trip_through_the_model_file(trained):
    fitted, loaded, _ = trained
    assert loaded.novelty == fitted.novelty and loaded.novelty.calibrated


def test_tampered_calibration_is_refused(trained):
    from phmm_pyro.system.novelty import NoveltyModel

    state = trained[0].novelty.state_dict()
    prims = trained[0].primitives
    for edit in ({"thresholds": {prims[0]: float("nan")}},
                 {"ranges": {**state["ranges"], "duration": [3.0, 1.0]}},
                 {"thresholds": {"not a primitive": 1.0}},
                 {"box": [[0.0, 0.0], [1.0]]},
                 {"factor": 0.0}):
        with pytest.raises(ModelFileError, match="novelty calibration"):
            NoveltyModel.from_state(json.loads(json.dumps({**state, **edit})), prims, 2)


def test_a_file_without_calibration_loads_with_rule_checks(trained, heldout, tmp_path):
    from phmm_pyro import MotionLanguageSystem

    old = trained[0]
    saved, old.novelty = old.novelty, None  # what a file written before the flag holds
    try:
        path = old.save(tmp_path / "old.safetensors")
    finally:
        old.novelty = saved
    loaded = MotionLanguageSystem.load(path)
    assert loaded.novelty is not None and not loaded.novelty.calibrated
    d = heldout[0]
    assert not loaded.describe((d.t, d.pos), env=d.env).novel
    far = loaded.describe((d.t, d.pos + 100.0), env=d.env)
    assert far.novel and far.novelty[0].startswith("position")


def test_strict_refuses_a_novel_motion(trained, heldout):
    from phmm_pyro.system.novelty import NovelMotionError

    d = heldout[0]
    with pytest.raises(NovelMotionError, match="novel motion \\(strict\\): position") as e:
        trained[1].describe((d.t, d.pos + 100.0), env=d.env, strict=True)
    assert isinstance(e.value, QueryError)
    assert not trained[1].describe((d.t, d.pos), env=d.env, strict=True).novel


def test_online_flag_is_causal_and_latched(trained, heldout):
    from phmm_pyro.online import OnlineRecognizer

    system = trained[1]
    d = next(d for d in heldout if d.primitive == "go straight")
    rec = OnlineRecognizer(system, env=d.env)
    first = rec.update(d.t[0], d.pos[0, 0] + 100.0, d.pos[0, 1])
    assert first.novel and first.novelty[0].startswith("position")
    assert rec.update(d.t[1], d.pos[1, 0], d.pos[1, 1]).novel  # latched until reset
    rec.reset()
    flags = [rec.update(tk, x, y).novel for tk, (x, y) in zip(d.t, d.pos, strict=True)]
    assert not any(flags)
    rec.reset()
    rng = np.random.default_rng(1)
    still = d.pos[0] + 5e-4 * rng.normal(size=d.pos.shape)
    flags = [rec.update(tk, x, y) for tk, (x, y) in zip(d.t, still, strict=True)]
    k = next(i for i, e in enumerate(flags) if e.novel)
    assert flags[k].novelty[0].startswith("too little motion") and 0 < k < len(d.t) - 1


def test_generate_query_novelty_reuses_the_query_flags(trained):
    system = trained[1]
    lo, hi = system.env_ranges["box_size"]
    far = system.generate("turn left", {"box_size": hi + 10 * (hi - lo)})
    assert far.novel and "far outside the taught environment" in far.novelty[0]
    assert not system.generate("turn left", {"box_size": (lo + hi) / 2}).novel


def _cli(command, overrides, capsys):
    from phmm_pyro.cli import compose_config
    from phmm_pyro.cli.common import one_line_errors

    cfg = compose_config(command.__name__, overrides)
    try:
        with one_line_errors():
            command(cfg)
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


def test_cli_warning_line_and_strict_refusal(trained, heldout, tmp_path, capsys):
    from phmm_pyro.cli.describe import describe
    from phmm_pyro.cli.recognize import recognize

    path = trained[2]
    d = heldout[0]
    far = tmp_path / "far.csv"
    pd.DataFrame({"t": d.t, "x": d.pos[:, 0] + 100.0, "y": d.pos[:, 1]}).to_csv(far,
                                                                                 index=False)
    base = [f"model_path={path}", f"trajectory={far}", f"env.box_size={d.env['box_size']}"]
    code, err = _cli(describe, base, capsys)
    assert code == 0 and "warning: novel motion: position (100" in err
    code, err = _cli(describe, [*base, "strict=true"], capsys)
    assert code == 2 and err.strip().splitlines()[-1].startswith(
        "error: novel motion (strict): position")
    out = tmp_path / "rec.csv"
    code, err = _cli(recognize, [*base, f"out={out}"], capsys)
    assert code == 0 and "warning: novel motion: position" in err and "(from t = 0.00 s)" in err
    assert pd.read_csv(out)["novel"].all()
    out.unlink()
    code, err = _cli(recognize, [*base, f"out={out}", "strict=true"], capsys)
    assert code == 2 and "error: novel motion (strict)" in err and not out.exists()

