"""mcrender: a differentiable Monte Carlo renderer in PyTorch for studying rendering estimators."""

__version__ = "0.1.0"
