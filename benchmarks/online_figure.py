"""The README's online-recognition figure: a held-out motion against a sentence that names
another primitive whose path parts from it late.

    python benchmarks/online_figure.py model_path=MODEL [out=docs/online_recognition.png]
        [performed="go behind the box left"] [said="go to the left of the box"]
        [box_size=2] [test_seed=1]

The model must have been trained on another seed of the same scenario (``phmm-train
model=generalized`` uses seed 0). Prints when the disagreement flag rises.
"""

from __future__ import annotations

import numpy as np
from omegaconf import OmegaConf

from phmm_pyro import MotionLanguageSystem
from phmm_pyro.data import make_navigation_dataset
from phmm_pyro.online import OnlineRecognizer, plot_recognition, recognize_trajectory

DEFAULTS = {"model_path": None, "out": "docs/online_recognition.png",
            "performed": "go behind the box left", "said": "go to the left of the box",
            "box_size": 2.0, "test_seed": 1}


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    if not cfg.model_path:
        raise SystemExit("error: pass model_path=PATH/model.safetensors")
    system = MotionLanguageSystem.load(cfg.model_path)
    test = make_navigation_dataset(seed=int(cfg.test_seed), n_per_primitive=10)
    d = next(x for x in test.by_primitive(cfg.performed)
             if x.sentence == cfg.performed and x.env["box_size"] == float(cfg.box_size))
    rec = OnlineRecognizer(system, env=dict(d.env), sentence=cfg.said)
    table = recognize_trajectory(rec, d.t, d.xy)
    # The remainder predicted at half the motion, from the motion alone.
    half = len(d.t) // 2
    rec.reset()
    for k in range(half):
        rec.update(d.t[k], *d.xy[k])
    rest = rec.predict_remainder(rec.estimate.best, use_sentence=False)
    plot_recognition(table, d.xy, cfg.out, named=rec.named, remainder=rest)
    flagged = np.flatnonzero(table.disagreement.to_numpy())
    at = "never" if not flagged.size else f"at {100 * d.t[flagged[0]] / d.t[-1]:.0f} %"
    print(f"{d.demo_id}: said {cfg.said!r}, flag {at} of the motion; best at the end "
          f"{table.best.iloc[-1]}; wrote {cfg.out}")


if __name__ == "__main__":
    main()
