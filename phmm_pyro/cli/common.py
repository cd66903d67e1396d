"""Shared command-line helpers: the config directory, one-line errors, ``env.NAME=VALUE``."""

from __future__ import annotations

import contextlib
import logging
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["CONFIG_DIR", "UserError", "check_output_path", "compose_config", "config_dir",
           "env_from", "load_system", "normalise_overrides", "one_line_errors", "required",
           "run_command"]



def config_dir() -> str:
    """The Hydra config directory: ``phmm_pyro/conf`` in an installed wheel (where the
    build maps the top-level ``conf/`` to), else the top-level ``conf/`` of the checkout the
    package is imported from (an editable install, or ``PYTHONPATH`` on a checkout)."""
    package = Path(__file__).resolve().parents[1]
    for candidate in (package / "conf", package.parent / "conf"):
        if (candidate / "train.yaml").is_file():
            return str(candidate)
    raise FileNotFoundError(f"no Hydra configs (train.yaml) in {package / 'conf'} or "
                            f"{package.parent / 'conf'}: reinstall phmm-pyro")


CONFIG_DIR = config_dir()
"""The Hydra config directory (:func:`config_dir`)."""

log = logging.getLogger(__name__)


class UserError(Exception):
    """A bad query or input: reported in one line, exit status 2."""


_ENV_OVERRIDE = re.compile(r"^env\.[A-Za-z_][A-Za-z0-9_]*=")


_TEXT_OVERRIDE = re.compile(r"^(query|sentence)=(.*)$", flags=re.S)


def _quote_text(o: str) -> str:
    """``query=go behind the box left, slow`` as Hydra's quoted string: a sentence is text,
    and Hydra would read its comma as a sweep or a list."""
    m = _TEXT_OVERRIDE.match(o)
    if m is None:
        return o
    value = m.group(2)
    if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
        return o  # already quoted for Hydra
    escaped = value.replace("'", "\\'")
    return f"{m.group(1)}='{escaped}'"


def normalise_overrides(overrides: Sequence[str]) -> list[str]:
    """``env.NAME=VALUE`` for any NAME: the ``env`` node starts empty, so Hydra would need
    ``+env.NAME``; the commands add it (``++``: add or replace) so users never type it.
    ``query=`` and ``sentence=`` are quoted, so a sentence may hold commas."""
    return [f"++{o}" if _ENV_OVERRIDE.match(o) else _quote_text(o) for o in overrides]


def compose_config(config_name: str, overrides: Sequence[str] = ()):
    """The config a command would run with, composed without running it (tests, notebooks)."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name, overrides=normalise_overrides(list(overrides)))


def _user_error_types() -> tuple[type[BaseException], ...]:
    """The exceptions that mean bad input, not a bug. The library's own types are looked up
    only where their module is loaded already (nothing raised them otherwise), so entering
    :func:`one_line_errors` imports nothing heavy."""
    types: list[type[BaseException]] = [UserError, FileNotFoundError, KeyError, TypeError,
                                         ValueError]
    for module, name in (("phmm_pyro.errors", "PhmmError"),
                         ("phmm_pyro.io.errors", "ModelFileError"),
                         ("phmm_pyro.data.format", "DemonstrationFormatError")):
        if module in sys.modules:
            types.append(getattr(sys.modules[module], name))
    return tuple(types)


@contextlib.contextmanager
def one_line_errors():
    """Turn the library's input errors into ``error: ...`` on stderr and exit code 2."""
    try:
        yield
    except Exception as e:
        if not isinstance(e, _user_error_types()):
            raise
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"error: {msg}", file=sys.stderr)
        sys.exit(2)


def env_from(cfg) -> dict:
    """The ``env`` node as ``{name: float}``, without unset (null) entries."""
    from omegaconf import OmegaConf

    env = OmegaConf.to_container(cfg.env, resolve=True) if cfg.get("env") is not None else {}
    out = {}
    for k, v in env.items():
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise UserError(f"environment feature {k!r} must be a number, got {v!r}")
        out[k] = float(v)
    return out


def required(cfg, key: str, example: str) -> str:
    """``cfg[key]`` as text, or one clear error naming it (instead of Hydra's traceback)."""
    value = cfg.get(key)
    if value is None:
        raise UserError(f"missing {key}=: give {key}={example}")
    return str(value)  # an empty value is the library's to refuse, in its own words


def check_output_path(path, what: str, suffixes: Sequence[str]):
    """An output path, checked before any work: not a directory, a known extension.
    ``None``/empty -> ``None``."""
    if path is None or str(path) == "":
        return None
    p = Path(str(path))
    if p.is_dir() or str(path).endswith(("/", "\\")):
        raise UserError(f"{what}={path} is a directory; give a file name, e.g. "
                        f"{what}={p / ('out' + suffixes[0])}")
    if p.suffix.lower() not in suffixes:
        raise UserError(f"{what}={path}: unsupported file type {p.suffix or '(none)'!r}; "
                        f"use {' or '.join(suffixes)}")
    return p


def load_system(model_path, device="cpu"):
    """The model file at ``model_path`` on ``device``, with the obstacles of the scenario it
    was trained on (its config's ``data``; none for a scenario that has none): what every
    command generates with. Returns ``(system, scenario or None)``."""
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.scenarios import scenario_from_config

    system = MotionLanguageSystem.load(model_path, device=device or "cpu")
    scenario = scenario_from_config(system.config)
    if scenario is not None:
        system.obstacles = scenario.obstacles
    return system, scenario


def run_command(config_name: str, command: Callable, errors: bool = True) -> None:
    """Run ``command(cfg)`` under Hydra with the package's configs and ``sys.argv``'s overrides
    (the body of every console script's ``main``)."""
    import hydra

    sys.argv = [sys.argv[0], *normalise_overrides(sys.argv[1:])]

    def task(cfg) -> None:
        if errors:
            with one_line_errors():
                command(cfg)
        else:
            command(cfg)

    hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name=config_name)(task)()
