"""mcrender: a differentiable Monte Carlo renderer in PyTorch for studying rendering estimators."""

__version__ = "0.1.0"

from . import collector as _collector  # noqa: E402

_collector.import_torch()  # (torch's import without collections: mcrender.collector)
