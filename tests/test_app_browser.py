"""``phmm-app`` in a real browser: headless Chromium from the operating system's packages,
driven by Playwright (no browser download), against ``phmm-app`` started on a free port.

The page exposes the numbers it plots (``window.phmmApp.state``), so every check compares
numbers with the library's own answer for the same input, not pixels.
"""

from __future__ import annotations

import json
import shutil
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_app import cli_error, start_app, stop  # one way to start phmm-app (tests/ is on sys.path)

CHROMIUM = next((p for p in ("/usr/bin/chromium", "/usr/bin/chromium-browser",
                             shutil.which("chromium") or "") if p and Path(p).is_file()), None)
playwright_api = pytest.importorskip("playwright.sync_api",
                                     reason="playwright is not installed (pip install -e .[dev])")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium at /usr/bin/chromium: "
                                "install the Debian packages chromium and chromium-driver")
# The machine's closed network refuses background connections: keep Chromium from trying.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
SMALL = ["data.n_per_primitive=6", "n_states=5", "thmm.max_iter=15"]


def train_small(out_dir, overrides=()):
    """A small navigation model through ``phmm-train``'s own function (its config saved, so
    the scene's obstacles are known); a few seconds."""
    from phmm_pyro.cli.common import compose_config
    from phmm_pyro.cli.train import train

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return train(compose_config("train", ["evaluate=false", *SMALL, *overrides]),
                     out_dir=out_dir)["model_path"]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    return train_small(tmp_path_factory.mktemp("app_model"))


@pytest.fixture(scope="module")
def system(model_file):
    # loaded as the app loads it: with the training scenario's obstacles
    from phmm_pyro.cli.common import load_system

    return load_system(model_file)[0]


@pytest.fixture(scope="module")
def server(model_file, tmp_path_factory):
    proc, url, _ = start_app(f"model_path={model_file}", cache=tmp_path_factory.mktemp("cache"))
    yield url
    stop(proc)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    with playwright_api.sync_playwright() as pw:
        profile = tmp_path_factory.mktemp("chromium_profile")
        context = pw.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
            viewport={"width": 1400, "height": 900}, accept_downloads=True)
        yield context
        context.close()


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    """Where the screenshots go (a test artefact: pytest's tmp directory)."""
    return tmp_path_factory.mktemp("app_screenshots")


@pytest.fixture
def page(browser, server):
    pg = browser.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(server)
    pg.wait_for_selector("#status[data-state=ready]", timeout=60_000)
    yield pg
    pg.close()
    assert not errors, errors


def wait_query(page, after: int) -> int:
    """Wait until the page has shown a query answered after number ``after``."""
    page.wait_for_function(f"Number(document.getElementById('scene').dataset.queryId) > {after}"
                           " && !document.querySelector('#scene').dataset.pending",
                           timeout=30_000)
    page.wait_for_timeout(300)  # a later keystroke's answer, if any, lands too
    return int(page.eval_on_selector("#scene", "e => e.dataset.queryId"))


def query_id(page) -> int:
    return int(page.eval_on_selector("#scene", "e => e.dataset.queryId"))


def test_typed_sentence_and_box_slider_draw_what_generate_gives(page, system, shots):
    before = query_id(page)
    page.fill("#sentence", "go behind the box left")
    wait_query(page, before)
    # Move the box slider as a person would: click on its track, then two arrow keys.
    slider = page.locator("#slider-box_size")
    box = slider.bounding_box()
    before = query_id(page)
    page.mouse.click(box["x"] + 0.72 * box["width"], box["y"] + box["height"] / 2)
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    wait_query(page, before)
    value = page.input_value("#num-box_size")
    assert value == slider.input_value() and abs(float(value) - 2.0) > 0.5  # it moved
    shown = page.evaluate("phmmApp.state.generated")
    assert shown["sentence"] == "go behind the box left"
    assert shown["env"] == {"box_size": float(value)}
    ref = system.generate("go behind the box left", {"box_size": float(value)})
    for col in ref.trajectory.columns:
        np.testing.assert_allclose(shown["trajectory"][col], ref.trajectory[col].to_numpy(),
                                   rtol=1e-12, atol=1e-12)
    assert shown["primitive"] == ref.primitive
    assert shown["duration"] == pytest.approx(ref.duration, rel=1e-12)
    assert shown["obstacles"] == [list(b) for b in system.scene_obstacles(
        {"box_size": float(value)})]
    assert len(shown["demos"]) == len(system.nearest_demos(ref.primitive, ref.theta)) > 0
    assert shown["warnings"] == [f"warning: {w}" for w in ref.warnings]
    assert page.inner_text("#primitive").startswith(ref.primitive)
    # extrapolation beyond the training range (1-3) is marked on the control
    assert (page.inner_text("#badge-box_size") == "extrapolating") == (float(value) > 3.0)
    page.screenshot(path=str(shots / "generate.png"))


def test_download_is_the_csv_phmm_generate_writes(page, model_file, tmp_path):
    from phmm_pyro.cli.common import compose_config
    from phmm_pyro.cli.generate import generate

    before = query_id(page)
    page.fill("#sentence", "turn left fast")
    page.fill("#num-box_size", "2.5")
    wait_query(page, before)
    with page.expect_download() as info:
        page.click("#download")
    got = Path(info.value.path()).read_text()
    out = tmp_path / "traj.csv"
    generate(compose_config("generate", [f"model_path={model_file}", "query=turn left fast",
                                         "env.box_size=2.5", f"out={out}"]))
    assert got == out.read_text()


@pytest.mark.parametrize("field, text, overrides", [
    ("#num-box_size", "0", ["query=go to the left of the box", "env.box_size=0"]),
    ("#sentence", "fly to the moon", ["query=fly to the moon", "env.box_size=2"]),
    ("#num-box_size", "abc", ["query=go to the left of the box", "env.box_size=abc"]),
    ("#sentence", "", ["query=", "env.box_size=2"]),
])
def test_bad_input_shows_the_command_lines_message_and_the_page_recovers(
        page, model_file, capsys, field, text, overrides):
    before = query_id(page)
    page.fill("#sentence", "go to the left of the box")
    page.fill("#num-box_size", "2")
    wait_query(page, before)
    assert page.evaluate("phmmApp.state.generated") is not None
    expected = cli_error(f"model_path={model_file}", *overrides, capsys=capsys)
    assert expected.startswith("error: ") and "\n" not in expected
    before = query_id(page)
    page.fill(field, text)
    wait_query(page, before)
    assert page.inner_text("#message") == expected
    assert page.evaluate("phmmApp.state.generated") is None
    # the page keeps working: a good query after the refusal draws again
    before = query_id(page)
    page.fill("#sentence", "go to the left of the box")
    page.fill("#num-box_size", "1.5")
    wait_query(page, before)
    assert page.inner_text("#message") == ""
    shown = page.evaluate("phmmApp.state.generated")
    assert shown["primitive"] == "go to the left of the box"
    assert shown["env"] == {"box_size": 1.5}


def replay_as_pointer(page, t, xy, shot=None):
    """The samples as real mouse input on the scene, each at its own time since the first
    (``shot``: a screenshot half-way, the pointer still down)."""
    to_client = [page.evaluate(f"phmmApp.toClient({float(x)!r}, {float(y)!r})") for x, y in xy]
    page.mouse.move(*to_client[0])
    start = time.perf_counter()
    page.mouse.down()
    for k, (tk, (cx, cy)) in enumerate(zip(t[1:], to_client[1:], strict=True)):
        if shot is not None and k == len(t) // 2:
            page.screenshot(path=str(shot))
        wait = start + (tk - t[0]) - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        page.mouse.move(cx, cy)
    page.mouse.up()
    page.wait_for_function("phmmApp.state.estimates.length === phmmApp.state.samples.length"
                           " && document.getElementById('described').dataset.done",
                           timeout=30_000)


def offline(system, samples, sentence, env):
    """The same samples through an OnlineRecognizer in this process."""
    from phmm_pyro.online import OnlineRecognizer

    rec = OnlineRecognizer(system, env=env, sentence=sentence)
    return [rec.update(t, *coords) for t, *coords in samples]  # (t, x, y[, z]) rows


def first_settled(best: list) -> int:
    """The sample from which the best primitive stays the final one."""
    k = len(best) - 1
    while k > 0 and best[k - 1] == best[-1]:
        k -= 1
    return k


@pytest.fixture(scope="module")
def held_out():
    from phmm_pyro.data import make_navigation_dataset

    ds = make_navigation_dataset(seed=11, n_per_primitive=1, primitives=("turn left",))
    return ds[0]


@pytest.mark.parametrize("sentence, flagged", [("turn left", False), ("turn right", True)])
def test_drawn_demo_is_recognised_live_as_offline(page, system, held_out, shots, sentence,
                                                  flagged):
    page.check("#mode-draw")
    page.fill("#sentence", sentence)
    page.fill("#num-box_size", str(held_out.env["box_size"]))
    page.wait_for_timeout(200)
    name = f"draw_{'flag' if flagged else 'agree'}"
    replay_as_pointer(page, held_out.t, held_out.xy, shot=shots / f"{name}_halfway.png")
    state = page.evaluate("phmmApp.state")
    samples = state["samples"]
    assert len(samples) >= 0.9 * len(held_out.t)  # real input: a few may share a time stamp
    ref = offline(system, samples, sentence, dict(held_out.env))
    live = state["estimates"]
    assert [e["i"] for e in live] == list(range(len(samples)))
    assert [e["best"] for e in live] == [r.best for r in ref]
    for e, r in zip(live, ref, strict=True):
        assert e["probabilities"] == pytest.approx(r.probabilities, rel=1e-9, abs=1e-12)
    settled = first_settled([e["best"] for e in live])
    assert settled == first_settled([r.best for r in ref])
    assert live[-1]["best"] == held_out.primitive
    bars = page.eval_on_selector_all("#live-bars .bar", "bs => bs.map(b => [b.dataset.primitive,"
                                     " Number(b.dataset.p)])")
    assert dict(bars) == pytest.approx(ref[-1].probabilities, rel=1e-9, abs=1e-12)
    flags = [r.disagreement for r in ref]
    first_ref = flags.index(True) if any(flags) else None
    assert state["firstFlag"] == first_ref
    if flagged:  # the typed sentence names another primitive: the flag is raised
        assert first_ref is not None
    assert page.get_attribute("#flag", "data-raised") == (
        "false" if first_ref is None else "true")
    assert state["remainder"] is not None and len(state["remainder"]["x"]) >= 1
    described = state["described"]
    assert described["primitive"] in system.primitives and described["sentence"]
    assert set(described["env"]) == {"box_size"}
    page.screenshot(path=str(shots / f"{name}.png"))
    (shots / f"{name}.json").write_text(json.dumps(
        {"samples": samples, "first_flag": state["firstFlag"], "settled": settled,
         "page_round_trip_ms": state["rtts"]}))


def test_bad_upload_shows_the_recognize_commands_message(page, model_file, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,0,0\n0.02,0,0.01\n0.02,0,0.02\n")
    expected = cli_error(f"model_path={model_file}", f"trajectory={bad}", "env.box_size=2",
                         f"out={tmp_path / 'r.csv'}", capsys=capsys, command="recognize")
    page.check("#mode-draw")
    page.set_input_files("#upload", str(bad))
    page.wait_for_function("document.getElementById('message').textContent !== ''")
    assert page.inner_text("#message") == expected.replace(str(bad), "bad.csv")


def test_uploaded_trajectory_is_recognised_as_offline(page, system, held_out, tmp_path):
    import pandas as pd

    path = tmp_path / "demo.csv"
    pd.DataFrame({"t": held_out.t, "x": held_out.xy[:, 0], "y": held_out.xy[:, 1]}).to_csv(
        path, index=False)
    page.check("#mode-draw")
    page.fill("#sentence", "")
    page.fill("#num-box_size", str(held_out.env["box_size"]))
    page.wait_for_timeout(200)
    page.set_input_files("#upload", str(path))
    page.wait_for_function("document.getElementById('described').dataset.done"
                           " && phmmApp.state.estimates.length === phmmApp.state.samples.length",
                           timeout=60_000)
    state = page.evaluate("phmmApp.state")
    assert [s[0] for s in state["samples"]] == held_out.t.tolist()  # the file's own times
    ref = offline(system, state["samples"], None, dict(held_out.env))
    assert [e["best"] for e in state["estimates"]] == [r.best for r in ref]
    assert state["estimates"][-1]["best"] == held_out.primitive
    assert page.inner_text("#message") == ""


# ---- other models: 3-D and two environment features (each its own server; slow) ----------
def serve_page(browser, model_file, cache):
    """``phmm-app`` on ``model_file`` and a page on it, ready; returns (process, page,
    page errors)."""
    proc, url, _ = start_app(f"model_path={model_file}", cache=cache)
    pg = browser.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(url)
    pg.wait_for_selector("#status[data-state=ready]", timeout=60_000)
    return proc, pg, errors


@pytest.mark.slow
def test_three_d_model_drawn_in_a_plane_is_recognised_as_offline(browser, tmp_path, shots):
    """A 3-D model (reach3d, direction3d): the view shows two axes with the third as colour;
    a stroke drawn in the x-z plane at the chosen y streams t, x, y, z, recognised live as
    an OnlineRecognizer in this process recognises the same samples."""
    from test_app import _reach_demo

    from phmm_pyro.cli.common import load_system

    model_file = train_small(tmp_path, ["data=reach3d", "features=direction3d",
                                        "data.n_per_primitive=4"])
    system = load_system(model_file)[0]
    proc, page, errors = serve_page(browser, model_file, tmp_path / "cache")
    try:
        info = page.evaluate("phmmApp.state.info")
        assert page.is_visible("#view-controls")
        options = page.eval_on_selector_all("#plane option", "os => os.map(o => o.textContent)")
        assert [o.split()[0] for o in options] == [v["name"] for v in info["planes"]]
        # generate: the path in the default view, with z in the trajectory for the colour
        before = query_id(page)
        page.fill("#sentence", "reach over the obstacle")
        page.fill("#num-height", "0.15")
        wait_query(page, before)
        shown = page.evaluate("phmmApp.state.generated")
        ref = system.generate("reach over the obstacle", {"height": 0.15})
        np.testing.assert_allclose(shown["trajectory"]["z"], ref.trajectory["z"], rtol=1e-12)
        page.screenshot(path=str(shots / "generate_3d.png"))
        # draw in the x-z plane at y = 0.01
        page.select_option("#plane", str([v["name"] for v in info["planes"]].index("x-z")))
        assert page.get_attribute("#scene", "data-plane") == "x-z"
        page.check("#mode-draw")
        assert page.is_visible("#depth-row") and page.inner_text("#depth-name") == "y"
        page.fill("#num-depth", "0.01")
        page.fill("#sentence", "reach over the obstacle")
        page.wait_for_timeout(200)
        demo = _reach_demo()
        replay_as_pointer(page, demo.t, demo.xy[:, [0, 2]])
        state = page.evaluate("phmmApp.state")
        samples = state["samples"]
        assert len(samples) >= 0.9 * len(demo.t) and all(len(s) == 4 for s in samples)
        assert {s[2] for s in samples} == {0.01}  # every sample lies in the drawing plane
        ref = offline(system, samples, "reach over the obstacle", {"height": 0.15})
        live = state["estimates"]
        assert [e["best"] for e in live] == [r.best for r in ref]
        for e, r in zip(live, ref, strict=True):
            assert e["probabilities"] == pytest.approx(r.probabilities, rel=1e-9, abs=1e-12)
        assert live[-1]["best"] == demo.primitive
        assert state["remainder"] is not None and len(state["remainder"]["z"]) >= 1
        assert state["described"]["primitive"] in system.primitives
        # a drawing plane that is not a number: one line on the page, no stroke
        page.fill("#num-depth", "abc")
        strokes = state["strokeId"]
        cx, cy = page.evaluate("phmmApp.toClient(0.1, 0.1)")
        page.mouse.move(cx, cy)
        page.mouse.down()
        page.mouse.up()
        assert page.inner_text("#message") == 'error: the drawing plane\'s y is not a number ("abc")'
        assert page.evaluate("phmmApp.state.strokeId") == strokes
        page.screenshot(path=str(shots / "draw_3d.png"))
    finally:
        page.close()
        stop(proc)
    assert not errors, errors


@pytest.mark.slow
def test_every_environment_feature_is_set_on_the_page(browser, two_feature_file, tmp_path):
    """A two-feature own-data model (box_size, mass): each feature has its slider and field,
    and the generated motion is the library's for the values set on both."""
    from test_app import _train

    from phmm_pyro.cli.common import load_system

    model_file = _train(tmp_path, ["data=file", f"data.path={two_feature_file}"])
    system = load_system(model_file)[0]
    proc, page, errors = serve_page(browser, model_file, tmp_path / "cache")
    try:
        names = page.eval_on_selector_all("#env .feature input[type=range]",
                                          "ss => ss.map(s => s.id)")
        assert names == [f"slider-{n}" for n in system.env_names]
        assert not page.is_visible("#view-controls")  # a planar model: one view
        before = query_id(page)
        page.fill("#sentence", "turn left slow")
        page.fill("#num-box_size", "2.5")
        page.fill("#num-mass", "1.4")
        wait_query(page, before)
        slider = page.locator("#slider-mass")  # and the slider, as a person moves it
        before = query_id(page)
        slider.focus()
        page.keyboard.press("ArrowLeft")
        wait_query(page, before)
        mass = float(page.input_value("#num-mass"))
        assert mass < 1.4
        shown = page.evaluate("phmmApp.state.generated")
        assert shown["env"] == {"box_size": 2.5, "mass": mass}
        ref = system.generate("turn left slow", {"box_size": 2.5, "mass": mass})
        for c in ref.trajectory.columns:
            np.testing.assert_allclose(shown["trajectory"][c], ref.trajectory[c], rtol=1e-12,
                                       atol=1e-12)
    finally:
        page.close()
        stop(proc)
    assert not errors, errors
