"""Shared command-line helpers: the config directory, one-line errors, ``env.NAME=VALUE``."""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["BOUNDARY_ERRORS", "CONFIG_DIR", "UserError", "check_output_path", "check_run_dir",
           "compose_config", "config_dir", "env_from", "error_message", "load_system",
           "normalise_overrides", "one_line_errors", "required", "run_command",
           "user_error_types"]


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
        # already quoted for Hydra: its text still is text (no interpolation)
        inner = _NO_INTERPOLATION.sub(r"\\${", value[1:-1])
        return f"{m.group(1)}={value[0]}{inner}{value[0]}"
    escaped = _NO_INTERPOLATION.sub(r"\\${", value.replace("'", "\\'"))
    return f"{m.group(1)}='{escaped}'"


_NO_INTERPOLATION = re.compile(r"(?<!\\)\$\{")
"""``${`` in a sentence: escaped, so OmegaConf keeps ``${oc.env:HOME}`` as the text it is."""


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


BOUNDARY_ERRORS: tuple[type[BaseException], ...] = (FileNotFoundError,)
"""The standard exceptions the library raises deliberately at its boundary for bad input,
reported as user errors besides the library's own types: a model, data or trajectory file
that is not there. Nothing else of the standard types is: a ``KeyError``, ``TypeError`` or
``ValueError`` out of the library is a bug and keeps its traceback."""


def user_error_types() -> tuple[type[BaseException], ...]:
    """The exceptions that mean bad input, not a bug: :class:`UserError`, the library's own
    :class:`~phmm_pyro.errors.PhmmError` hierarchy (data, query, model file, configuration,
    output path) and :data:`BOUNDARY_ERRORS`."""
    from phmm_pyro.errors import PhmmError

    return (UserError, PhmmError, *BOUNDARY_ERRORS)


def error_message(exc: BaseException) -> str | None:
    """The one line (without ``error: ``) the command line prints for ``exc``, or ``None``
    when ``exc`` is not a user error (a bug: it keeps its traceback)."""
    if not isinstance(exc, user_error_types()):
        return None
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


@contextlib.contextmanager
def one_line_errors():
    """Turn the library's input errors into ``error: ...`` on stderr and exit code 2;
    anything else propagates (a traceback, exit 1)."""
    try:
        yield
    except Exception as e:
        msg = error_message(e)
        if msg is None:
            raise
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
    """An output path, checked before any work: not a directory, a known extension, an
    existing parent directory that is writable, not an existing read-only file (a symbolic
    link is checked through to its target, which is what is written). ``None``/empty ->
    ``None``."""
    from phmm_pyro.io.files import check_writable

    if path is None or str(path) == "":
        return None
    p = Path(str(path))
    if p.is_dir() or str(path).endswith(("/", "\\")):
        raise UserError(f"{what}={path} is a directory; give a file name, e.g. "
                        f"{what}={p / ('out' + suffixes[0])}")
    if p.suffix.lower() not in suffixes:
        raise UserError(f"{what}={path}: unsupported file type {p.suffix or '(none)'!r}; "
                        f"use {' or '.join(suffixes)}")
    check_writable(p, what)
    return p


def check_run_dir(path) -> Path:
    """A training's run directory, checked before any work: not an existing file, and
    creatable or writable (its nearest existing ancestor a writable directory)."""
    from phmm_pyro.io.errors import OutputPathError

    p = Path(str(path))
    if p.exists() and not p.is_dir():
        raise OutputPathError(f"run directory {p} is a file; give another hydra.run.dir")
    existing = p if p.exists() else next(a for a in p.parents if a.exists())
    if not existing.is_dir():
        raise OutputPathError(f"run directory {p}: {existing} is a file")
    if not (os.access(existing, os.W_OK | os.X_OK) and existing.stat().st_mode & 0o222):
        raise OutputPathError(f"run directory {p}: {existing} is not writable")
    return p


def instantiate_config(node, what: str):
    """``hydra.utils.instantiate(node)`` for a config group of the package's own configs
    (``data``, ``features``, ...): a missing mandatory value (``data.path=???``) or a user
    error raised by the class (wrapped by Hydra in ``InstantiationException``) comes out as
    the library's :class:`~phmm_pyro.errors.ConfigError` / the class's own error, in one
    line; anything else keeps its traceback."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate
    from omegaconf import OmegaConf
    from omegaconf.errors import MissingMandatoryValue

    from phmm_pyro.errors import ConfigError

    missing = sorted(k for k in node if OmegaConf.is_missing(node, k)) if node else []
    if missing:
        raise ConfigError(f"{what}: missing {', '.join(f'{what}.{k}=' for k in missing)} "
                          f"(e.g. {what}.{missing[0]}=demos.csv)")
    try:
        return instantiate(node)
    except MissingMandatoryValue as e:
        raise ConfigError(f"{what}: {str(e).splitlines()[0]}") from e
    except InstantiationException as e:
        cause = e.__cause__
        if cause is not None and error_message(cause) is not None:
            raise cause from None
        raise


def load_system(model_path, device="cpu"):
    """The model file at ``model_path`` on ``device``, with the obstacles of the scenario it
    was trained on (its config's ``data``; none for a scenario that has none): what every
    command generates with. Returns ``(system, scenario or None)``.

    The scenario is one of the package's own classes picked by name from a fixed table
    (:func:`~phmm_pyro.scenarios.scenario_from_config`), built with its defaults: nothing in
    the file chooses what code runs or with which arguments."""
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.scenarios import scenario_from_config

    system = MotionLanguageSystem.load(model_path, device=device or "cpu")
    scenario = scenario_from_config(system.config)
    if scenario is not None:
        system.obstacles = scenario.obstacles
    elif isinstance(system.config.get("data"), dict):
        print(f"warning: {model_path}: the scenario it was trained on is not one of this "
              "package's; no obstacles are known", file=sys.stderr)
    return system, scenario


def _run_dir_override(overrides: Sequence[str]) -> str | None:
    """The value of a ``hydra.run.dir=DIR`` override, unquoted, or ``None``."""
    for o in overrides:
        m = re.match(r"^\+{0,2}hydra\.run\.dir=(.*)$", o, flags=re.S)
        if m:
            value = m.group(1)
            if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
                value = value[1:-1]
            return value if "${" not in value else None  # Hydra resolves an interpolation
    return None


def run_command(config_name: str, command: Callable, errors: bool = True) -> None:
    """Run ``command(cfg)`` under Hydra with the package's configs and ``sys.argv``'s overrides
    (the body of every console script's ``main``)."""
    import hydra

    sys.argv = [sys.argv[0], *normalise_overrides(sys.argv[1:])]
    run_dir = _run_dir_override(sys.argv[1:])
    if run_dir is not None and config_name == "train":
        with one_line_errors():  # before Hydra makes it (a file there: Hydra's traceback)
            check_run_dir(run_dir)

    def task(cfg) -> None:
        if errors:
            with one_line_errors():
                command(cfg)
        else:
            command(cfg)

    hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name=config_name)(task)()
