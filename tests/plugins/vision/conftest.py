import pytest
import torch


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    # the CI machine has 2 shared cores: one thread avoids oversubscription stalls
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
