import numpy as np
import pytest

from phygile.core.gl import select_gl_backend

select_gl_backend()  # before anything imports mujoco (it reads MUJOCO_GL once): test_render needs headless GL

from phygile.robot import G1  # noqa: E402


@pytest.fixture(scope="session")
def robot() -> G1:
    return G1()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
