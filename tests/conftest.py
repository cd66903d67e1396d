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
