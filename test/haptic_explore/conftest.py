"""Pin BLAS/OpenMP pools to one thread: the machine is shared and small-matrix GP algebra is
slower multi-threaded."""

import pytest
from threadpoolctl import threadpool_limits


@pytest.fixture(autouse=True)
def _single_thread():
    with threadpool_limits(1):
        yield
