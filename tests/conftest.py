"""Fixtures shared by the test modules."""
import zlib

import pytest
import torch


@pytest.fixture
def gen(request) -> torch.Generator:
    """A CPU generator seeded from the test's id: reproducible inputs, different for every test."""
    return torch.Generator().manual_seed(zlib.crc32(request.node.nodeid.encode()))


@pytest.fixture
def restore_num_threads():
    """Puts torch's intra-op thread count back after a test that changes it."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def one_thread():
    """One intra-op thread for the test (then the old count back): tiny tensors gain nothing from threads,
    and on a shared machine OpenMP threads that wait for a busy core make the tests several times slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
