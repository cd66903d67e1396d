import numpy as np
import pytest
import torch

torch.set_default_dtype(torch.float64)


def pytest_configure(config):
    # Numerical warnings are errors: code must never produce overflow/NaN silently.
    config.addinivalue_line("filterwarnings", "error::RuntimeWarning")


@pytest.fixture(scope="session")
def navigation():
    from phmm_pyro.data import make_navigation_dataset

    return make_navigation_dataset(seed=0)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def with_mass(dataset, masses=(0.5, 1.0, 1.5, 2.0), seed=0):
    """The navigation demos plus ``mass``: :func:`phmm_pyro.scenarios.navigation.with_mass`
    (its one home; this name stays for the tests that import it from here)."""
    from phmm_pyro.scenarios.navigation import with_mass as add_mass

    return add_mass(dataset, masses, seed)


@pytest.fixture(scope="session")
def two_feature_file(tmp_path_factory):
    """A CSV with env_box_size and env_mass (7 primitives x 6 demos)."""
    from phmm_pyro.data import make_navigation_dataset, save_demonstrations

    path = tmp_path_factory.mktemp("two_features") / "demos.csv"
    return save_demonstrations(with_mass(make_navigation_dataset(seed=3, n_per_primitive=6)),
                               path)


def small_thmms(primitives, seed=5, n_per_primitive=9):
    """A small navigation set of ``primitives``, its heading sequences and 4-state phase
    tHMMs fitted to them: ``(data, seqs, thmms)`` (the device and NumPy-path tests' model)."""
    import warnings

    from phmm_pyro.data import make_navigation_dataset
    from phmm_pyro.invariants import InvariantEncoder
    from phmm_pyro.models import ConvergenceWarning, fit_thmms

    data = make_navigation_dataset(seed=seed, n_per_primitive=n_per_primitive,
                                   primitives=primitives)
    enc = InvariantEncoder("heading")
    seqs = {p: [np.column_stack([d.t, enc.encode(d.t, d.xy).values])
                for d in data.by_primitive(p)] for p in primitives}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        thmms = fit_thmms(seqs, n_states=4, time_axis="phase", max_iter=15, device="cpu")
    return data, seqs, thmms
