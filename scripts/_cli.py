"""Shared command-line helpers: one-line errors, environment from the config."""

from __future__ import annotations

import contextlib
import sys

from omegaconf import OmegaConf


class UserError(Exception):
    """A bad query or input: reported in one line, exit status 2."""


@contextlib.contextmanager
def one_line_errors():
    """Turn the library's input errors into ``error: ...`` on stderr and exit code 2."""
    from phmm_pyro import ModelFileError
    from phmm_pyro.data import DemonstrationFormatError

    try:
        yield
    except (UserError, ModelFileError, DemonstrationFormatError, FileNotFoundError, KeyError,
            TypeError, ValueError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"error: {msg}", file=sys.stderr)
        sys.exit(2)


def env_from(cfg) -> dict:
    """The ``env`` node without unset (null) entries."""
    env = OmegaConf.to_container(cfg.env, resolve=True) if cfg.get("env") is not None else {}
    out = {}
    for k, v in env.items():
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise UserError(f"environment feature {k!r} must be a number, got {v!r}")
        out[k] = float(v)
    return out
