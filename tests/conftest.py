import os

import numpy as np
import pytest
import torch

from phygile.core.gl import select_gl_backend

select_gl_backend()  # before anything imports mujoco (it reads MUJOCO_GL once): test_render needs headless GL

from phygile.robot import G1  # noqa: E402

# under pytest-xdist (`make test`) the cores are shared out among the workers: torch's intra-op threads of one
# worker must not wait on threads the other workers have preempted (code that sets its own count still does)
_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _workers > 1:
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // _workers))


@pytest.fixture(scope="session")
def robot() -> G1:
    return G1()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
