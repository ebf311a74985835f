"""Independent uniform random numbers, reproducible from (seed, stream) on a given device."""
from __future__ import annotations

import torch
from torch import Tensor


def _mix(seed: int, stream: int) -> int:
    # splitmix64-style hash so neighbouring (seed, stream) pairs give unrelated generators
    x = (seed * 0x9E3779B97F4A7C15 + stream * 0xBF58476D1CE4E5B9 + 0x94D049BB133111EB) & (2**64 - 1)
    x ^= x >> 31
    x = (x * 0xBF58476D1CE4E5B9) & (2**64 - 1)
    x ^= x >> 27
    return x & (2**63 - 1)


class Sampler:
    """Draws (n,) and (n, 2) uniforms in [0, 1) from one generator per (seed, stream).

    Example:
        >>> s = Sampler(seed=3, stream=0)
        >>> u = s.next_2d(5)  # (5, 2)
    """

    def __init__(self, seed: int = 0, stream: int = 0, device="cpu", dtype=torch.float32):
        self.device = torch.device(device)
        self.dtype = dtype
        self.gen = torch.Generator(device=self.device)
        self.gen.manual_seed(_mix(int(seed), int(stream)))

    def next_1d(self, n: int) -> Tensor:
        u = torch.rand(n, generator=self.gen, device=self.device, dtype=self.dtype)
        return u.clamp_max(1 - 2 ** -24)

    def next_2d(self, n: int) -> Tensor:
        u = torch.rand(n, 2, generator=self.gen, device=self.device, dtype=self.dtype)
        return u.clamp_max(1 - 2 ** -24)
