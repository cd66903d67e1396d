"""``phmm-app``: the interactive page. Type a command and watch the motion change with the
words and the scene; draw a motion and watch it recognised live.

    phmm-app [model_path=PATH] [host=127.0.0.1] [port=8765] [open_browser=true]

Serves the page on ``http://HOST:PORT/`` (127.0.0.1 unless told otherwise) and prints the
address. The model file comes only from the command line; without ``model_path`` the
embedded navigation model is trained once into the user's cache directory
(``$XDG_CACHE_HOME/phmm-pyro``) and reused after that.
"""

from __future__ import annotations

import logging

from .common import UserError, run_command

__all__ = ["app", "load_model", "main", "serve"]

log = logging.getLogger(__name__)


def load_model(cfg):
    """The :class:`~phmm_pyro.app.AppModel` of ``cfg``: its model file (or the default
    model, trained on first use) with ``phmm-generate``'s policy keys applied."""
    from phmm_pyro.app import AppModel, ensure_default_model
    from phmm_pyro.system import GenerationPolicy

    from .common import load_system
    from .generate import POLICY_KEYS

    policy = GenerationPolicy(**{k: cfg[k] for k in POLICY_KEYS if cfg.get(k) is not None})
    path = cfg.get("model_path")
    if path is None or str(path) == "":
        overrides = [str(o) for o in (cfg.get("default_train") or ())]
        path = ensure_default_model(overrides)
    # the scene's obstacles come from the scenario the model was trained on, as for generate
    system, _ = load_system(path, cfg.get("device") or "cpu")
    system.policy = policy
    return AppModel(system, source=str(path))


def serve(asgi, host: str, port: int, open_browser: bool = False) -> None:
    """Run ``asgi`` under uvicorn on ``host:port`` (0: a free port), printing the address
    once the socket listens (a client may connect from then on)."""
    import socket

    import uvicorn

    try:
        sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        # No Nagle on the connections (accepted sockets inherit it): a small estimate sent
        # behind a large predicted remainder would otherwise wait for the client's delayed
        # ACK (~40 ms on Linux).
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.bind((host, int(port)))
        sock.listen(128)  # connections wait in the backlog until uvicorn accepts them
    except (OSError, OverflowError, ValueError) as e:
        raise UserError(f"cannot listen on {host}:{port}: {e}") from None
    sock.set_inheritable(True)
    bound = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{bound}/"
    print(f"phmm-app: serving {url} (Ctrl-C to stop)", flush=True)
    if open_browser:
        import webbrowser

        webbrowser.open(url)
    config = uvicorn.Config(asgi, log_level="warning", ws="auto", lifespan="off")
    uvicorn.Server(config).run(sockets=[sock])


def app(cfg):
    """Load the model of ``cfg`` and serve the page until interrupted."""
    from phmm_pyro.app import create_app

    port = cfg.get("port")
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise UserError(f"port={port!r}: expected an integer in 0..65535")
    model = load_model(cfg)
    log.info(f"model: {model.source} ({len(model.system.primitives)} primitives, "
             f"environment {list(model.system.env_names)})")
    serve(create_app(model), str(cfg.host), port, bool(cfg.get("open_browser")))


def main() -> None:
    """Console script ``phmm-app``."""
    run_command("app", app)


if __name__ == "__main__":
    main()
