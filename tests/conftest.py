import os
import tempfile

import pytest
import torch


def pytest_configure(config):
    # compiled renders' packages (mcrender.aot) go to a directory of this run: a developer's warm
    # packages would make MCRENDER_COMPILE=auto compile renders that the tests expect eager
    os.environ["MCRENDER_AOT_DIR"] = tempfile.mkdtemp(prefix="mcrender-aot-")


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(1234)


def random_unit(n, gen=None, dtype=torch.float32):
    d = torch.randn(n, 3, generator=gen, dtype=dtype)
    return d / d.norm(dim=-1, keepdim=True)
