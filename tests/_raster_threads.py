"""A fixture for the raster tests: one intra-op thread on the shared test machine."""
import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """OpenMP threads contending with other processes made renders ~50x slower; one thread avoids it."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
