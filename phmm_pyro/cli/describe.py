"""``phmm-describe``: trajectory -> primitive, theta and a sentence.

    phmm-describe model_path=PATH trajectory=FILE.csv [env.NAME=VALUE ...] [device=cpu]
        [uncertainty=true] [strict=true]

FILE.csv has columns t, x, y (and z for 3-D models): e.g. the output of ``phmm-generate``, or
one demo of a dataset. Environment features left unset are estimated by maximum likelihood;
``uncertainty=true`` also prints their posterior (MAP, mean, 90 % interval, the method), at
the per-feature likelihood temperatures ``phmm-train`` calibrated and stored in the model
file.
A motion unlike everything taught prints ``warning: novel motion: REASON`` (one line per
reason); ``strict=true`` refuses it instead (one ``error:`` line, exit 2).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from .common import UserError, env_from, required, run_command

__all__ = ["describe", "main", "novelty_warnings", "one_trajectory", "posterior_lines",
           "read_trajectory"]

log = logging.getLogger(__name__)


def one_trajectory(table, path, demo_id=None):
    """The one trajectory of a file: all its rows, or those of ``demo_id`` when it holds
    several demonstrations (a dataset file); one clear error otherwise."""
    if "demo_id" not in table.columns:
        if demo_id is not None:
            raise UserError(f"demo_id={demo_id} given, but {path} has no demo_id column")
        return table
    ids = list(dict.fromkeys(table["demo_id"].astype(str)))
    if demo_id is None:
        if len(ids) > 1:
            raise UserError(f"trajectory={path} holds {len(ids)} demonstrations; describe "
                            f"takes one: add demo_id=ID (e.g. demo_id={ids[0]})")
        return table
    rows = table[table["demo_id"].astype(str) == str(demo_id)]
    if rows.empty:
        raise UserError(f"trajectory={path} has no demonstration demo_id={demo_id} "
                        f"(have e.g. {ids[:3]})")
    return rows


def read_trajectory(path):
    """The table of a trajectory file, or one clear error: no file, an empty file, a file
    that is not CSV, a header without any sample."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise UserError(f"no trajectory file at {path}")
    try:
        table = pd.read_csv(path)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError) as e:
        raise UserError(f"trajectory={path}: not a CSV table "
                        f"({str(e).strip().splitlines()[0] if str(e).strip() else e})") from None
    if table.empty:
        raise UserError(f"trajectory={path} has no samples (a header only?)")
    return table


def novelty_warnings(system, model_path, reasons, suffix="") -> None:
    """``warning: novel motion: REASON`` on stderr per reason, and one line when the model
    file has no novelty calibration (saved before it: rule checks only)."""
    novelty = getattr(system, "novelty", None)
    if novelty is None or not novelty.calibrated:
        print(f"warning: {model_path}: no novelty calibration (saved before it); only the "
              "speed, extent and scene checks run", file=sys.stderr)
    for r in reasons:
        print(f"warning: novel motion: {r}{suffix}", file=sys.stderr)


def describe(cfg):
    """Describe the trajectory file ``cfg.trajectory`` with the model ``cfg.model_path``."""
    from phmm_pyro import MotionLanguageSystem

    model_path = required(cfg, "model_path", "PATH/model.safetensors")
    path = Path(required(cfg, "trajectory", "FILE.csv (columns t, x, y)"))
    traj = one_trajectory(read_trajectory(path), path, cfg.get("demo_id"))
    system = MotionLanguageSystem.load(model_path, device=cfg.get("device") or "cpu")
    uncertainty = _flag(cfg.get("uncertainty", False), "uncertainty")
    res = system.describe(traj, env=env_from(cfg), uncertainty=uncertainty,
                          strict=_flag(cfg.get("strict", False), "strict"))
    novelty_warnings(system, model_path, res.novelty)
    log.info(f"primitive:   {res.primitive} (p = {res.probabilities[res.primitive]:.3f})")
    log.info(f"environment: {res.env}")
    words = [w for w, v in zip(system.library.vocabulary.words, res.theta, strict=False) if v]
    log.info(f"theta words: {words}")
    log.info(f"sentence:    {res.sentence}")
    for line in posterior_lines(res.env_posterior):
        log.info(line)
    return res


def _flag(value, name) -> bool:
    if isinstance(value, bool):
        return value
    if str(value).lower() in ("true", "false"):
        return str(value).lower() == "true"
    raise UserError(f"{name}={value!r}: expected true or false")


def posterior_lines(posterior) -> list[str]:
    """The lines ``phmm-describe uncertainty=true`` prints: the method, then per unknown
    feature its MAP, posterior mean, central interval and likelihood temperature."""
    if not posterior:
        return []
    level = f"{posterior['_level']:.0%}"
    tau = posterior["_temperature"]
    out = [f"posterior:   {posterior['_method']} ({level} intervals, likelihood temperature "
           f"per feature)"]
    for name, v in posterior.items():
        if not name.startswith("_"):
            out.append(f"  {name}: MAP {v['map']:.4g}, mean {v['mean']:.4g}, {level} "
                       f"interval [{v['low']:.4g}, {v['high']:.4g}], temperature "
                       f"{tau[name]:.3g}")
    return out


def main() -> None:
    """Console script ``phmm-describe``."""
    run_command("describe", describe)


if __name__ == "__main__":
    main()
