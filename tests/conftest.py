import numpy as np
import pytest

from phygile.robot import G1


@pytest.fixture(scope="session")
def robot() -> G1:
    return G1()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
