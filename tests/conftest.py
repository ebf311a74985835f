import os
import tempfile

# The suite runs in parallel workers (README: pytest -n logical) on few cores: OpenMP threads that
# spin while they wait would make each worker's torch ops wait on a descheduled partner (many
# times slower, mcrender.threads); passive waiting costs a quiet single run nothing measurable.
# (Set before torch is imported, which reads it once; subprocesses of the tests inherit it.)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest  # noqa: E402
import torch  # noqa: E402


def pytest_configure(config):
    # compiled renders' packages (mcrender.aot) go to a directory of this run: a developer's warm
    # packages would make MCRENDER_COMPILE=auto compile renders that the tests expect eager
    os.environ["MCRENDER_AOT_DIR"] = tempfile.mkdtemp(prefix="mcrender-aot-")


def pytest_collection_modifyitems(session, config, items):
    # the longest tests first: parallel workers (pytest -n) then finish together instead of one
    # of them starting a minute-long test when the others are done (a stable sort: the rest keep
    # their order)
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(1234)


def random_unit(n, gen=None, dtype=torch.float32):
    d = torch.randn(n, 3, generator=gen, dtype=dtype)
    return d / d.norm(dim=-1, keepdim=True)
