"""Tests of sa_moe.eval: one torch thread (2 shared cores)."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def ellsa_cfg():
    """The tiny ELLSA experiment's composed config."""
    from sa_moe.conf import compose

    return compose(["experiment=ellsa"])
