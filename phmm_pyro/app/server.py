"""The ASGI application behind ``phmm-app``: a static page, a JSON API and a WebSocket for
the live drawing stream (Starlette; served by uvicorn).

Routes
------
``GET /``                   the page (``static/index.html``), its script and style
``GET /api/model``          :meth:`AppModel.info`
``POST /api/generate``      ``{"sentence", "env": {name: text}}`` -> :meth:`AppModel.generate`
``POST /api/generate.csv``  the same query -> the CSV ``phmm-generate`` writes
``POST /api/obstacles``     ``{"env"}`` -> the scene's obstacles
``POST /api/trajectory``    ``{"name", "text"}`` (an uploaded CSV) -> its checked samples
                            (``t``, ``x``, ``y`` and, for a 3-D model, ``z``)
``WS /ws/draw``             ``start`` / ``sample`` (``t, x, y``, and ``z`` for a 3-D model) /
                            ``end`` messages -> estimates,
                            remainders and the description (see ``static/app.js``)

A user error answers ``{"error": "error: ..."}`` (HTTP 400, or an ``error`` message on the
socket) with the command line's own line; anything else is a bug, logged with its
traceback and answered 500 with one line, so the page never hangs on a failed request.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from importlib import resources

from .model import AppModel, DrawSession, error_line

__all__ = ["create_app"]

log = logging.getLogger(__name__)

STATIC = resources.files("phmm_pyro.app") / "static"
MAX_UPLOAD = 20_000_000  # bytes of an uploaded trajectory CSV


def create_app(model: AppModel):
    """The Starlette application serving ``model``.

    Generation and description run in a worker thread under one lock (the system is shared
    and not written for concurrent calls); the drawing stream's per-sample update runs on
    the event loop (a fraction of a millisecond), so a slow query never delays a sample by
    more than the GIL's switch interval.
    """
    from starlette.applications import Starlette
    from starlette.concurrency import run_in_threadpool
    from starlette.responses import HTMLResponse, JSONResponse, Response
    from starlette.routing import Mount, Route, WebSocketRoute
    from starlette.staticfiles import StaticFiles
    from starlette.websockets import WebSocketDisconnect

    lock = threading.Lock()

    def locked(fn, *args):
        with lock:
            return fn(*args)

    def failure(exc: BaseException, status: int = 400):
        line = error_line(exc)
        if line is None:
            log.exception("internal error")
            return JSONResponse({"error": f"internal error: {type(exc).__name__}: {exc}"},
                                status_code=500)
        return JSONResponse({"error": line}, status_code=status)

    async def body(request) -> dict:
        from phmm_pyro.cli.common import UserError

        raw = await request.body()
        if len(raw) > MAX_UPLOAD:
            raise UserError(f"request of {len(raw)} bytes is over {MAX_UPLOAD}")
        try:
            data = json.loads(raw or b"{}")
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise UserError("request body is not JSON") from None
        if not isinstance(data, dict):
            raise UserError("request body must be a JSON object")
        return data

    async def page(request):
        return HTMLResponse((STATIC / "index.html").read_text(encoding="utf-8"))

    async def no_icon(request):
        return Response(status_code=204)

    async def info(request):
        return JSONResponse(await run_in_threadpool(locked, model.info))

    async def generate(request):
        try:
            q = await body(request)
            out = await run_in_threadpool(locked, model.generate, q.get("sentence"),
                                          q.get("env") or {})
        except Exception as e:  # noqa: BLE001 - every failure answers, never hangs
            return failure(e)
        return JSONResponse(out)

    async def generate_csv(request):
        try:
            q = await body(request)
            text = await run_in_threadpool(locked, model.csv, q.get("sentence"),
                                           q.get("env") or {})
        except Exception as e:  # noqa: BLE001
            return failure(e)
        return Response(text, media_type="text/csv", headers={
            "Content-Disposition": 'attachment; filename="traj.csv"'})

    async def obstacles(request):
        try:
            q = await body(request)
            out = await run_in_threadpool(locked, model.obstacles, q.get("env") or {})
        except Exception as e:  # noqa: BLE001
            return failure(e)
        return JSONResponse({"obstacles": out})

    async def trajectory(request):
        try:
            q = await body(request)
            t, xy = await run_in_threadpool(locked, model.read_trajectory,
                                            str(q.get("text", "")),
                                            str(q.get("name") or "upload.csv"),
                                            q.get("demo_id"))
        except Exception as e:  # noqa: BLE001
            return failure(e)
        return JSONResponse({"t": t.tolist(),
                             **{a: xy[:, i].tolist() for i, a in enumerate(model.axes)}})

    async def draw(ws):
        await ws.accept()
        session = None
        tasks = set()  # descriptions under way (kept referenced)

        async def send(msg):
            await ws.send_text(json.dumps(msg))

        def background(coro):
            task = asyncio.ensure_future(coro)
            tasks.add(task)
            task.add_done_callback(tasks.discard)

        async def describe(s):
            try:
                msg = await run_in_threadpool(locked, s.describe)
            except Exception as e:  # noqa: BLE001
                msg = {"type": "error", "message": error_line(e) or
                       f"internal error: {type(e).__name__}: {e}"}
                if error_line(e) is None:
                    log.exception("describe failed")
            try:
                await send(msg)
            except (WebSocketDisconnect, RuntimeError):
                pass

        try:
            while True:
                try:
                    msg = json.loads(await ws.receive_text())
                    kind = msg.get("type")
                except (json.JSONDecodeError, AttributeError):
                    await send({"type": "error", "message": "error: message is not JSON"})
                    continue
                try:
                    if kind == "start":
                        session = None  # a refused start leaves no stroke behind
                        session = await run_in_threadpool(
                            locked, DrawSession, model, msg.get("sentence"),
                            msg.get("env") or {})
                        await send({"type": "started", "named": session.named})
                    elif kind == "sample":
                        if session is None:
                            await send({"type": "error", "on": "sample",
                                        "message": "error: no stroke started"})
                            continue
                        out = session.sample(msg.get("t"), msg.get("x"), msg.get("y"),
                                             msg.get("z"))
                        out["seq"] = msg.get("seq")
                        await send(out)
                        # after the estimate is out: the next sample is ~16 ms away
                        rem = session.remainder()
                        if rem is not None:
                            await send(rem)
                    elif kind == "end":
                        if session is not None and len(session.t) > 1:
                            background(describe(session))
                        session = None
                    elif kind == "ping":
                        await send({"type": "pong", "seq": msg.get("seq")})
                    else:
                        await send({"type": "error",
                                    "message": f"error: unknown message type {kind!r}"})
                except WebSocketDisconnect:
                    raise
                except Exception as e:  # noqa: BLE001 - the stroke goes on, the page too
                    line = error_line(e)
                    if line is None:
                        log.exception("draw stream")
                        line = f"internal error: {type(e).__name__}: {e}"
                    await send({"type": "error", "message": line, "seq": msg.get("seq"),
                                "on": kind})
        except WebSocketDisconnect:
            pass

    routes = [
        Route("/", page),
        Route("/favicon.ico", no_icon),
        Route("/api/model", info),
        Route("/api/generate", generate, methods=["POST"]),
        Route("/api/generate.csv", generate_csv, methods=["POST"]),
        Route("/api/obstacles", obstacles, methods=["POST"]),
        Route("/api/trajectory", trajectory, methods=["POST"]),
        WebSocketRoute("/ws/draw", draw),
        Mount("/static", app=StaticFiles(directory=str(STATIC)), name="static"),
    ]
    return Starlette(routes=routes)
