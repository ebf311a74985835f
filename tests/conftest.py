import pytest
import torch


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(1234)


def random_unit(n, gen=None, dtype=torch.float32):
    d = torch.randn(n, 3, generator=gen, dtype=dtype)
    return d / d.norm(dim=-1, keepdim=True)
