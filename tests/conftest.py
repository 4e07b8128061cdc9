import os

import numpy as np
import pytest
import torch

import mvsdet  # noqa: F401  (registers modules, applies stack fixes)

# Tests are deterministic and fast on 2 cores.
torch.set_num_threads(min(2, os.cpu_count() or 1))


@pytest.fixture(autouse=True)
def _seed():
    np.random.seed(0)
    torch.manual_seed(0)
