"""`sobol`: Owen-scrambled Sobol points, padded per dimension (pbrt-v4's PaddedSobolSampler).

Each 2D purpose at a vertex (light point, BSDF direction, ...) takes the first two Sobol
dimensions at point index i, scrambled independently per (seed, pixel, dimension, copy) by a
hash-based nested (Owen) scramble; 1D purposes take the first Sobol dimension. The point index i
is the pixel's sample number j passed through a hashed permutation of [0, 2^m), 2^m ≥ spp, also
per dimension: that decorrelates the dimensions of one sample (padding), while
each 2D projection of a pixel's spp samples stays an Owen-scrambled (0, m, 2)-net when spp = 2^m
(every elementary interval of area 1/spp holds exactly one point). For spp not a power of two
every sample is still exactly uniform (unbiased); the pixel's points are a random subset of the
2^m-point net, so stratification is weaker.

Values depend only on (seed, pixel, sample number, dimension, copy): a render is the same for
every chunk size.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..registry import SAMPLERS
from .base import (
    I32,
    PatternSampler,
    Slot,
    derive,
    dimension,
    log2_ceil,
    nested_scramble,
    s32,
    shr,
    unit_from_reversed,
)

_TABLES = {}


def sobol_reversed_table(m: int, device) -> Tensor:
    """(2^m,) int32: the second Sobol dimension's 32-bit values at indices < 2^m, bit-reversed.

    Direction numbers of x + 1 (the second dimension): v_0 = 2^31, v_k = v_{k-1} XOR v_{k-1}/2;
    the value at i is the XOR of v_k over the set bits k of i. (The first dimension is the
    bit reversal of i itself, so its reversed value is i.)
    """
    key = (m, str(device))
    t = _TABLES.get(key)
    if t is None:
        v, vals = 1 << 31, torch.zeros(1, dtype=torch.int64)
        for _ in range(m):
            vals = torch.cat([vals, vals ^ v])
            v ^= v >> 1
        rev = torch.zeros_like(vals)
        for b in range(32):
            rev |= ((vals >> b) & 1) << (31 - b)
        rev = torch.where(rev >= 1 << 31, rev - (1 << 32), rev)
        t = _TABLES[key] = rev.to(I32).to(device)
    return t


def permute(j: Tensor, m: int, h: Tensor) -> Tensor:
    """A hashed bijection of [0, 2^m) (int32 in, int32 out), keyed by h (N,).

    Invertible steps on m-bit integers, alternating directions: XOR/add of keys, multiplication
    by odd numbers (low bits feed high ones) and xorshifts to the right (high bits feed low
    ones). A nested (Owen) scramble of j would not do here: it maps the digits of j in the same
    order as the point's digits, so two dimensions of one sample would share their coarse
    strata; this permutation pairs them pseudo-randomly, as pbrt-v4's PermutationElement does.
    """
    if m == 0:
        return torch.zeros_like(j)
    w = (1 << m) - 1
    s1, s2 = max(1, (m + 1) // 2), max(1, m // 3 + 1)
    x = (j ^ h) & w
    x = (x * (h | 1)) & w
    x = x ^ (x >> s1)
    x = (x * s32(0x2C1B3C6D | 1)) & w
    x = x ^ (x >> s2)
    x = (x + shr(h, 7)) & w
    x = (x * s32(0x297A2D39)) & w
    return x ^ (x >> s1)


@SAMPLERS.register
class SobolSampler(PatternSampler):
    """Owen-scrambled Sobol, padded per dimension; best with spp a power of two."""

    name = "sobol"
    parameters = ()

    def start(self, pix, index, spp):
        super().start(pix, index, spp)
        self.m = log2_ceil(self.spp)
        self.table = sobol_reversed_table(self.m, self.device)
        return self

    def _draw(self, k: int, purpose: str, at: Slot) -> Tensor:
        d = dimension(purpose, at.depth)
        h = self._seed(d, at)
        i = permute(self.j[at.lane], self.m, derive(h, 0))           # this dimension's point
        x = unit_from_reversed(nested_scramble(i, h), self.dtype)
        if k == 1:
            return x[:, None]
        y = unit_from_reversed(nested_scramble(self.table[i.long()], derive(h, 1)), self.dtype)
        return torch.stack([x, y], -1)
