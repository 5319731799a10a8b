import os

import pytest
import torch

os.environ.setdefault("MPLBACKEND", "Agg")
# The suite's matrices are small: one thread avoids BLAS thread hand-off costs that, on a
# loaded 2-core machine, were measured at several milliseconds per 80x80 Cholesky.
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
