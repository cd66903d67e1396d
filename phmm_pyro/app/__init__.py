"""The interactive page behind ``phmm-app``: generate a motion from a sentence and a scene,
draw a motion and watch it recognised live.

:mod:`.model` holds what the page asks of a trained system, free of any web framework;
:mod:`.server` serves it (Starlette, a WebSocket for the drawing stream); :mod:`.cache` trains
the default model once into the user's cache directory. The page itself (``static/``: plain
HTML, JavaScript and CSS, no CDN) ships with the package. docs/design.md, "The interactive
page", says why this framework.
"""

from __future__ import annotations

from .cache import cache_dir, default_model_path, ensure_default_model
from .model import AppModel, DrawSession, error_line, parse_env
from .server import create_app

__all__ = ["AppModel", "DrawSession", "cache_dir", "create_app", "default_model_path",
           "ensure_default_model", "error_line", "parse_env"]
