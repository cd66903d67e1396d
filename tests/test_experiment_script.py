"""benchmarks/phmm_experiment.py's records: which query was the worst, and the new
primitive's sentence recognition (issue 21's "every query", not only the mean)."""

from pathlib import Path

import pandas as pd
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture()
def experiment(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    import phmm_experiment

    return phmm_experiment


def test_summary_names_the_worst_query(experiment):
    sub = pd.DataFrame({"primitive": ["turn left"] * 3, "adverb": ["none", "fast", "slow"],
                        "box_size": [1.0, 5.0, 2.0], "position_error_pct": [0.5, 0.2, 3.0],
                        "endpoint_error_m": [0.0, 0.0, 0.0],
                        "duration_error_pct": [1.0, 9.5, 2.0]})
    row = experiment.summarise(sub)
    assert row["position_error_pct_max"] == 3.0
    assert row["worst_position_query"] == "turn left slow @ 2"
    assert row["duration_error_pct_max"] == 9.5
    assert row["worst_duration_query"] == "turn left fast @ 5"
    assert row["duration_error_pct"] == pytest.approx(12.5 / 3)


def test_recognition_of_the_new_primitive_with_each_adverb(experiment):
    """Three plain demos of the new primitive beside complete others: every sentence of it
    with an adverb names it (the modifiers are uninformative), in both language models."""
    from phmm_pyro.data import make_navigation_dataset

    data = experiment.new_primitive_dataset(make_navigation_dataset(
        seed=0, primitives=("go straight", "go behind the box right",
                            "go behind the box left")))
    assert sum(d.primitive == experiment.HELD_OUT for d in data) == 3
    r = experiment.recognition(data, [experiment.HELD_OUT])
    assert r["recognised_latent_wrong"] == 0 and r["recognised_naive_wrong"] == 0
    assert r["recognised_latent_min_p"] > 0.9 and r["recognised_naive_min_p"] > 0.9
    # a primitive none of whose words are its own is not recognised: the count can fail
    r = experiment.recognition(data, ["go behind the box"])
    assert r["recognised_latent_wrong"] == 5 and r["recognised_latent_min_p"] == 0.0
