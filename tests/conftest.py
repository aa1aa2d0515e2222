import numpy as np
import pytest

from codesign.loading import load_problem


@pytest.fixture(scope="session")
def planar():
    return load_problem("planar")[0]


@pytest.fixture(scope="session")
def slqr5():
    return load_problem("stochastic_lqr", {"d": "5", "R": "2"})[0]


@pytest.fixture(scope="session")
def msd():
    return load_problem("mass_spring_damper")[0]


def k_closed_form(rho, p=1.0, q=1.0, gamma=1.0):
    """k(ρ) of the stochastic LQR (paper §IV-B), with 4pqρ² (not 4pqρ)."""
    return (np.sqrt(q**2 * gamma**2 + 4 * p * q * rho**2) - gamma * q) / (2 * rho**2)
