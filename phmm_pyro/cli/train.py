"""``phmm-train``: train the whole system from a composed config.

    phmm-train model=generalized [data=lasa | data=file data.path=demos.csv] [hydra.run.dir=DIR]

Writes ``model.safetensors`` (first, so a failing evaluation loses nothing), then
``metrics.json`` and the log ``train.log`` into the run directory.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from .common import run_command

__all__ = ["train", "main"]

log = logging.getLogger(__name__)


def _stage(i, n, text):
    log.info(f"[{i}/{n}] {text}")
    return time.perf_counter()


def _evaluation_plan(mode, scenario) -> tuple[bool, bool]:
    """(ground truth?, cross-validation?) for ``cfg.evaluate``."""
    mode = {True: "auto", False: "false", None: "false"}.get(mode, str(mode).lower())
    plans = {"auto": (True, scenario.cross_validate), "cv": (True, True),
             "ground_truth": (True, False), "false": (False, False)}
    if mode not in plans:
        from phmm_pyro.errors import ConfigError

        raise ConfigError(f"evaluate={mode!r}: expected auto, cv, ground_truth or false")
    return plans[mode]


def _features_name(cfg) -> str:
    """The ``features`` config choice (``direction3d``, ``position``, ...) under Hydra, else the
    encoder's feature name: two choices may share an encoder (``heading`` and ``direction3d``)."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        choice = HydraConfig.get().runtime.choices.get("features")
        if choice:
            return str(choice)
    return str(cfg.features.features)


def _phmm_kwargs(cfg, features=None, dim: int = 2) -> dict:
    """``cfg.phmm`` for :class:`~phmm_pyro.phmm.ParametricHMM`; ``speed: auto`` (what
    ``model=generalized`` sets) is ``pooled`` with the effects parametrisation when the
    features have a speed to pool, and ``dependency`` otherwise (so that sweeps over
    ``parametrisation`` run). With effects, ``kinds`` is what the encoder ``features``
    declares its ``dim``-D features to be (``ConfigError``, one line, for a combination it
    cannot encode: refused here, before any fitting)."""
    from omegaconf import OmegaConf

    from phmm_pyro.errors import ConfigError

    kw = OmegaConf.to_container(cfg.phmm, resolve=True)
    effects = kw.get("parametrisation") == "effects"
    try:
        kinds = tuple(features.kinds(dim)) if effects and features is not None else None
    except ValueError as e:  # a feature set the encoder cannot give in dim-D
        raise ConfigError(str(e)) from e
    if kinds is not None:
        kw["kinds"] = list(kinds)
    has_speed = kinds is None or "speed" in kinds
    if kw.get("speed") == "auto":
        kw["speed"] = "pooled" if effects and has_speed else "dependency"
    elif kw.get("speed") == "pooled" and not has_speed:
        raise ConfigError(f"phmm.speed=pooled needs a speed feature; features "
                         f"{list(kinds)} have none (use phmm.speed=dependency)")
    from phmm_pyro.parametrisation.effects import PATHS

    path = kw.get("path", "auto")
    if path not in PATHS or (path == "geometric" and not (
            effects and kinds is not None and sorted(kinds) == ["angle", "speed"])):
        raise ConfigError(f"phmm.path={path} is not possible here: one of {list(PATHS)}; "
                          f"'geometric' needs parametrisation=effects with one speed and one "
                          f"angle feature (auto picks it where it applies)")
    return kw


def _check_trainable(data) -> None:
    """Refuse, before fitting, demonstrations the model file could not hold
    (:func:`~phmm_pyro.data.check_trainable`: a stationary or near-stationary demonstration,
    a tiny time step, named in one line), and print the teaching gaps
    (:func:`~phmm_pyro.data.teaching_gaps`: a primitive taught from one demonstration or one
    environment value) as ``warning:`` lines."""
    import sys

    from phmm_pyro.data import check_trainable, teaching_gaps

    check_trainable(data)
    for gap in teaching_gaps(data).values():
        for line in gap.messages():
            print(f"warning: {line}", file=sys.stderr)


def _check_loads(model_path) -> None:
    """Load the model file just written, with every check a later load makes: a run that
    exits 0 never leaves a model that cannot be read (the file is removed otherwise, and
    the error names what the loader refused)."""
    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.errors import DataError, ModelFileError

    try:
        MotionLanguageSystem.load(model_path)
    except ModelFileError as e:
        Path(model_path).unlink(missing_ok=True)
        raise DataError(f"the trained model does not load back, so nothing was kept: "
                        f"{e}") from e


def _env_calibration(cfg):
    """``cfg.env_calibration``: true (default: calibrate the environment posterior on
    held-out folds, :func:`~phmm_pyro.system.uncertainty.calibrate_env_posterior`), false,
    or a mapping of its keyword arguments (``folds``, ``max_per_primitive``, ``seed``)."""
    from omegaconf import DictConfig, OmegaConf

    from phmm_pyro.errors import ConfigError

    value = cfg.get("env_calibration", True)
    if isinstance(value, DictConfig):
        value = OmegaConf.to_container(value, resolve=True)
        unknown = set(value) - {"folds", "max_per_primitive", "seed", "level"}
        if unknown:
            raise ConfigError(f"env_calibration: unknown key(s) {sorted(unknown)}; expected "
                              "folds, max_per_primitive, seed, level")
        return value
    if not isinstance(value, bool):
        raise ConfigError(f"env_calibration={value!r}: expected true, false or a mapping")
    return value


def _log_env_calibration(calibration) -> None:
    if calibration is None:
        return
    cov = ", ".join(f"{k} {v:.0%}" for k, v in calibration.coverage.items())
    wid = ", ".join(f"{k} {v:.3g}" for k, v in calibration.mean_width.items())
    tau = ", ".join(f"{k} {v:.3g}" for k, v in calibration.temperature.items())
    log.info(f"      environment posterior: temperature {tau} "
             f"({calibration.method}), calibrated on {calibration.n_demos} held-out demos of "
             f"{calibration.folds} folds in {calibration.seconds:.1f} s: 90 % intervals cover "
             f"{cov} (mean width {wid})")


def train(cfg, out_dir: str | Path | None = None) -> dict:
    """Train from a composed config; returns ``{"system", "metrics", "model_path"}``.

    ``out_dir`` defaults to Hydra's run directory (when called under Hydra). The model is
    written before any metric is computed, so a failing evaluation loses nothing.
    """
    if out_dir is None:
        from hydra.core.hydra_config import HydraConfig

        out_dir = HydraConfig.get().runtime.output_dir
    out_dir = Path(out_dir)
    from .common import check_run_dir, one_line_errors

    with one_line_errors():
        check_run_dir(out_dir)
    from phmm_pyro.io.files import lock_run_dir

    with one_line_errors(), lock_run_dir(out_dir):
        return _train_locked(cfg, out_dir)


def _train_locked(cfg, out_dir: Path) -> dict:
    """:func:`train` while holding the run directory's lock."""
    n = 4
    target = str(cfg.data.get("_target_", "?"))
    t0 = _stage(1, n, f"loading data ({target.rsplit('.', 1)[-1]})")

    import warnings

    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from phmm_pyro import MotionLanguageSystem
    from phmm_pyro.evaluation import cross_validate
    from phmm_pyro.io.files import atomic_write
    from phmm_pyro.models import ConvergenceWarning
    from phmm_pyro.system import check_fit_inputs

    from .common import instantiate_config

    # configuration and data checked before any fitting
    scenario = instantiate_config(cfg.data, "data")
    data = scenario.load()
    check_fit_inputs(data, list(cfg.holdout), cfg.sharing.mode)
    features = instantiate_config(cfg.features, "features")
    phmm_kwargs = _phmm_kwargs(cfg, features, data.dim)
    _check_trainable(data)
    log.info(f"      {len(data)} demonstrations, {len(data.primitives)} primitives, "
             f"{data.dim}-D, environment {list(data.env_names)}")
    with_truth, with_cv = _evaluation_plan(cfg.get("evaluate", "auto"), scenario)
    thmm_kwargs = {**OmegaConf.to_container(cfg.thmm, resolve=True), "verbose": bool(cfg.get("verbose"))}
    settings = dict(features=features, n_states=int(cfg.n_states),
                    time_axis=cfg.time_axis.name, dependency=instantiate_config(cfg.dependency, "dependency"),
                    sharing=cfg.sharing.mode, holdout=list(cfg.holdout),
                    language=instantiate_config(cfg.language, "language"), thmm_kwargs=thmm_kwargs,
                    phmm_kwargs=phmm_kwargs)

    def fit(dataset, config=None, obstacles=None, env_calibration=False):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            return MotionLanguageSystem.fit(dataset, config=config, obstacles=obstacles,
                                            env_calibration=env_calibration, **settings)

    t1 = _stage(2, n, f"fitting tHMMs, PHMM samples, dependency "
                      f"({cfg.dependency._target_.rsplit('.', 1)[-1]}, {cfg.sharing.mode}) "
                      f"and the language models")
    system = fit(data, OmegaConf.to_container(cfg, resolve=True), obstacles=scenario.obstacles,
                 env_calibration=_env_calibration(cfg))
    fit_s = time.perf_counter() - t1
    _log_env_calibration(system.env_posterior)
    out_dir.mkdir(parents=True, exist_ok=True)
    model_path = system.save(out_dir / "model.safetensors")
    _check_loads(model_path)
    log.info(f"      saved {model_path} (loaded back with every check)")
    t2 = _stage(3, n, "evaluating" + (f" ({int(cfg.cv_folds)}-fold cross-validation by "
                                      "demonstration)" if with_cv else ""))
    dep = instantiate(cfg.dependency)()
    metrics = {"config": {"data": scenario.name,
                          "dependency": dep.kind + (
                              "_groups" if getattr(dep, "init", None) == "groups" else ""),
                          "parametrisation": cfg.phmm.get("parametrisation", "state"),
                          "theta_words": cfg.phmm.get("theta_words", "all"),
                          "speed": phmm_kwargs.get("speed", "dependency"),
                          "protocol": cfg.get("protocol", "complete"),
                          "sharing": cfg.sharing.mode, "n_states": int(cfg.n_states),
                          "features": _features_name(cfg), "time_axis": cfg.time_axis.name,
                          "language": cfg.language._target_.rsplit(".", 1)[-1],
                          "holdout": list(cfg.holdout), "seed": int(cfg.seed)},
               "n_demonstrations": len(data), "primitives": list(data.primitives),
               "dim": data.dim, "env_names": list(data.env_names),
               "fit_seconds": fit_s, "load_seconds": t1 - t0}
    if system.env_posterior is not None:
        metrics["env_posterior"] = system.env_posterior.to_dict()
    pairs = {(d.sentence, d.primitive) for d in data}
    recognised = sum(system.language_model.recognize(s).best == p for s, p in pairs)
    metrics["sentence_recognition"] = recognised / len(pairs)

    def write_metrics():
        with atomic_write(out_dir / "metrics.json", "w") as fh:
            json.dump(metrics, fh, indent=2)

    write_metrics()  # what is known so far, before the (long) evaluation
    truth = scenario.ground_truth(system, list(cfg.holdout)) if with_truth else None
    if truth is not None:
        metrics["ground_truth"], table = truth
        with atomic_write(out_dir / "ground_truth.csv", "w") as fh:
            table.to_csv(fh, index=False)
    cv = None
    if with_cv:
        cv = cross_validate(data, fit, n_folds=int(cfg.cv_folds), seed=int(cfg.seed),
                            progress=lambda f, k: log.info(f"      fold {f}/{k} done"))
        metrics["cross_validation"] = cv.to_dict()
        with atomic_write(out_dir / "cross_validation.csv", "w") as fh:
            cv.table.to_csv(fh, index=False)
    metrics["evaluate_seconds"] = time.perf_counter() - t2
    _stage(4, n, f"writing {out_dir}")
    write_metrics()
    log.info("")
    log.info(f"trained in {fit_s:.1f} s: {len(data.primitives)} primitives, sentence "
             f"recognition {metrics['sentence_recognition']:.0%}")
    if truth is not None:
        import pandas as pd

        log.info("ground truth:\n" + pd.DataFrame(metrics["ground_truth"]).round(3).to_string(
            index=False))
    if cv is not None:
        log.info(f"cross-validation ({cv.n_folds} folds, {len(cv.table)} held-out demos): " +
                 ", ".join(f"{k} {v:.3g}" for k, v in cv.overall.items()))
    log.info(f"\nmodel:   {model_path}\nmetrics: {out_dir / 'metrics.json'}")
    if cfg.get("paper_figures"):
        written = scenario.paper_figures(system, out_dir, dataset=data,
                                         holdout=list(cfg.holdout))
        log.info("figures: " + ", ".join(str(p) for p in written))
    return {"system": system, "metrics": metrics, "model_path": model_path}


def main() -> None:
    """Console script ``phmm-train``."""
    run_command("train", train, errors=False)


if __name__ == "__main__":
    main()
