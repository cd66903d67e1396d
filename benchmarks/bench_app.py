"""Latency of ``phmm-app`` against the running server: a changed query and a drawn sample.

    python benchmarks/bench_app.py out=app.csv [model_path=PATH] [n_queries=200]
        [n_demos=3] [rate=60] [browser=true]

Starts ``phmm-app model_path=PATH port=0`` (without ``model_path``: the default model, trained
once into the cache directory as ``phmm-app`` alone does) and measures, as a client on the
same machine:

- **changed query**: ``n_queries`` POSTs to ``/api/generate``, each with another sentence (the
  training sentences) and box size (uniform over the slider's range), one after the other;
  the server-side time (``server_ms``: inside the app, generation and the JSON payload) and
  the client's round trip;
- **drawn sample**: held-out navigation demonstrations resampled to ``rate`` Hz and streamed
  over the drawing WebSocket at that rate (one sample per tick, as a pointer would); the
  round trip from sending a sample to receiving its estimate, and the server's update time.
  The server predicts the remainder at most every 100 ms, after sending an estimate; the
  round trips of the samples whose estimate came behind such a remainder are shown apart.

With ``browser=true`` (needs playwright and /usr/bin/chromium) the same demonstrations are
also drawn on the page in headless Chromium as real mouse input at ``rate`` Hz, and the
page's own round trip (from the pointer event's handler sending a sample to its estimate's
arrival in the page) is a row too.

Targets (issue 22): changed query <= 50 ms server-side (median), drawn sample round trip
<= 10 ms at 60 Hz. Prints one table (median, p95, max, with the load average) and writes it as
CSV; the Markdown table is printed too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

DEFAULTS = {"out": "app.csv", "model_path": None, "n_queries": 200, "n_demos": 3,
            "rate": 60.0, "seed": 0, "browser": False}
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def start(model_path):
    args = [sys.executable, "-m", "phmm_pyro.cli.app", "port=0"]
    if model_path:
        args.append(f"model_path={model_path}")
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    for line in proc.stdout:
        print("  |", line.rstrip())
        if line.startswith("phmm-app: serving "):
            return proc, line.split()[2]
    raise SystemExit("phmm-app did not start")


def post(url, body):
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=60) as r:
        return json.loads(r.read())


def changed_queries(url, n, rng):
    info = json.loads(urllib.request.urlopen(url + "api/model", timeout=60).read())
    sentences = sorted(info["examples"].values())
    feats = info["env"]
    server, client = [], []
    for k in range(n + 10):
        env = {f["name"]: f"{rng.uniform(max(f['min'], 0.2 * f['train_min']), f['max']):.3f}"
               for f in feats}
        body = {"sentence": sentences[k % len(sentences)], "env": env}
        t0 = time.perf_counter()
        try:
            out = post(url + "api/generate", body)
        except urllib.error.HTTPError:  # a refused query (e.g. a box the policy refuses)
            continue
        dt = 1e3 * (time.perf_counter() - t0)
        if k >= 10:  # warm-up
            server.append(out["server_ms"])
            client.append(dt)
    return server, client


def drawn_samples(url, n_demos, rate, seed):
    from websockets.sync.client import connect

    from phmm_pyro.data import make_navigation_dataset

    demos = list(make_navigation_dataset(seed=seed + 100, n_per_primitive=1))[:int(n_demos)]
    rtt, server, after = [], [], []
    with connect(url.replace("http", "ws") + "ws/draw") as ws:
        for d in demos:
            ws.send(json.dumps({"type": "start", "sentence": d.sentence,
                                "env": {k: str(v) for k, v in d.env.items()}}))
            assert json.loads(ws.recv())["type"] == "started"
            t = np.arange(0.0, d.t[-1], 1.0 / rate)
            x, y = np.interp(t, d.t, d.xy[:, 0]), np.interp(t, d.t, d.xy[:, 1])
            tick = time.perf_counter()
            for k in range(len(t)):
                tick += 1.0 / rate
                t0 = time.perf_counter()
                ws.send(json.dumps({"type": "sample", "seq": k, "t": float(t[k]),
                                    "x": float(x[k]), "y": float(y[k])}))
                waited_for_remainder = False
                while True:
                    msg = json.loads(ws.recv())
                    if msg["type"] == "estimate":
                        break
                    waited_for_remainder |= msg["type"] == "remainder"
                rtt.append(1e3 * (time.perf_counter() - t0))
                after.append(waited_for_remainder)
                server.append(msg["server_ms"])
                time.sleep(max(tick - time.perf_counter(), 0.0))
            ws.send(json.dumps({"type": "end"}))
            while json.loads(ws.recv())["type"] != "described":
                pass
    return server, rtt, np.array(after)


def page_round_trips(url, n_demos, rate, seed):
    """The demonstrations drawn on the page as mouse input at ``rate`` Hz; the page's own
    round trips (``phmmApp.state.rtts``)."""
    import tempfile

    from playwright.sync_api import sync_playwright

    from phmm_pyro.data import make_navigation_dataset

    demos = list(make_navigation_dataset(seed=seed + 100, n_per_primitive=1))[:int(n_demos)]
    out = []
    with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path="/usr/bin/chromium", headless=True, args=CHROMIUM_ARGS,
            viewport={"width": 1280, "height": 800})
        page = ctx.new_page()
        page.goto(url)
        page.wait_for_selector("#status[data-state=ready]", timeout=120_000)
        page.check("#mode-draw")
        for d in demos:
            page.fill("#sentence", d.sentence)
            for k, v in d.env.items():
                page.fill(f"#num-{k}", str(v))
            t = np.arange(0.0, d.t[-1], 1.0 / rate)
            pts = [page.evaluate(f"phmmApp.toClient({float(x)!r}, {float(y)!r})")
                   for x, y in zip(np.interp(t, d.t, d.xy[:, 0]), np.interp(t, d.t, d.xy[:, 1]),
                                   strict=True)]
            page.mouse.move(*pts[0])
            page.mouse.down()
            start = time.perf_counter()
            for k in range(1, len(pts)):
                time.sleep(max(start + t[k] - time.perf_counter(), 0.0))
                page.mouse.move(*pts[k])
            page.mouse.up()
            page.wait_for_function("document.getElementById('described').dataset.done",
                                   timeout=60_000)
            out += page.evaluate("phmmApp.state.rtts")
        ctx.close()
    return out


def row(what, values, target=None):
    v = np.asarray(values)
    return {"measure": what, "n": len(v), "median_ms": float(np.median(v)),
            "p95_ms": float(np.percentile(v, 95)), "max_ms": float(v.max()),
            "target_ms": target, "load_1min": round(os.getloadavg()[0], 2)}


def markdown(table) -> str:
    def cell(v):
        return f"{v:.2f}" if isinstance(v, float) else ("" if v is None else str(v))

    lines = ["| " + " | ".join(table.columns) + " |", "|" + "---|" * len(table.columns)]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |"
              for r in table.astype(object).where(table.notna(), None).itertuples(index=False)]
    return "\n".join(lines)


def main():
    cfg = OmegaConf.merge(DEFAULTS, OmegaConf.from_cli())
    rng = np.random.default_rng(int(cfg.seed))
    proc, url = start(cfg.model_path)
    try:
        q_server, q_client = changed_queries(url, int(cfg.n_queries), rng)
        s_server, s_rtt, after = drawn_samples(url, int(cfg.n_demos), float(cfg.rate),
                                               int(cfg.seed))
        page = page_round_trips(url, int(cfg.n_demos), float(cfg.rate), int(cfg.seed)) \
            if cfg.browser else None
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    rate = f"{float(cfg.rate):g} Hz"
    table = pd.DataFrame([
        row("changed query, server-side", q_server, 50.0),
        row("changed query, client round trip", q_client),
        row(f"drawn sample at {rate}, round trip", s_rtt, 10.0),
        row("  of which behind a predicted remainder", np.asarray(s_rtt)[after]),
        row("  of which not", np.asarray(s_rtt)[~after]),
        row(f"drawn sample at {rate}, server update", s_server),
    ] + ([row(f"drawn on the page at {rate} (headless Chromium), round trip", page, 10.0)]
         if page else []))
    print(markdown(table))
    out = Path(cfg.out)
    table.to_csv(out, index=False)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
