"""`stratified`: jittered strata per pixel and dimension (pbrt-v4's StratifiedSampler idea).

For a pixel's spp samples, each 1D purpose splits [0, 1) into spp strata and each 2D purpose
[0, 1)^2 into an nx × ny grid (nx·ny = spp, nx the largest divisor of spp not above √spp; a
prime spp gives 1 × spp bands). Sample j takes stratum π(j) with a random jitter inside it,
where π is a bijection of [0, spp) drawn per (seed, pixel, dimension, copy): affine maps
x -> (a·x + b) mod spp (a coprime to spp, b uniform) alternating with conditional XORs
x -> x XOR c where that stays below spp (an involution) and transposes of the strata grid, so
that neither two dimensions of one sample nor two pixels are related by a fixed lattice. Every stratum gets exactly one sample,
and with the offsets independent per dimension every sample is exactly uniform on the unit cube
of its dimensions (unbiased).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..registry import SAMPLERS
from .base import I32, PatternSampler, Slot, derive, dimension, hash32, s32, shr


def grid(n: int):
    """(nx, ny), nx·ny = n, nx the largest divisor of n with nx ≤ √n."""
    nx = max(d for d in range(1, math.isqrt(n) + 1) if n % d == 0)
    return nx, n // nx


def permute_mod(j: Tensor, n: int, units: Tensor, h: Tensor, mask: int, nx: int, ny: int) -> Tensor:
    """A hashed bijection of [0, n) (int64), keyed by h (int32, (N,)); see the module docstring.

    Affine maps mod n alone keep x mod d a function of j mod d for every divisor d of n (for
    n = 2^k: low bits from low bits), which would tie the strata of two dimensions together;
    the transposes x = u·ny + v -> v·nx + u of the nx × ny grid carry high digits into low ones.
    """
    m = units.numel()
    k1, k2, k3, k4 = (shr(derive(h, 10 + i), 1).long() for i in range(4))  # 31-bit keys
    # keys -> [0, m) and [0, n) by multiply-shift (Lemire), not by division
    a1, a2 = units[(k1 * m) >> 31], units[(k3 * m) >> 31]
    b1, b2 = (k2 * n) >> 31, (k4 * n) >> 31
    if n * n + n < 2 ** 31:  # the affine maps fit int32, whose division is the cheaper one
        j, a1, a2, b1, b2 = (t.to(I32) for t in (j, a1, a2, b1, b2))
    x = (a1 * j + b1) % n
    y = x ^ (k3 & mask).to(x.dtype)
    x = torch.where(y < n, y, x)
    v = x // ny
    x = (x - v * ny) * nx + v  # the grid transpose u·ny + v -> v·nx + u
    return ((a2 * x + b2) % n).long()


def _unit(h: Tensor, dtype) -> Tensor:
    return shr(h, 8).to(dtype) * (2.0 ** -24)


@SAMPLERS.register
class StratifiedSampler(PatternSampler):
    """Jittered stratification per pixel and dimension (exactly one sample per stratum)."""

    name = "stratified"
    parameters = ()

    def start(self, pix, index, spp):
        super().start(pix, index, spp)
        n = self.spp
        units = torch.arange(max(n, 1), dtype=torch.int64)
        units = units[torch.gcd(units, torch.tensor(n)) == 1]
        self.units = units.to(self.device)
        self.nx, self.ny = grid(n)
        self.mask = (1 << max(n - 1, 0).bit_length()) - 1  # XOR keys stay below the next power of 2
        return self

    def _draw(self, k: int, purpose: str, at: Slot) -> Tensor:
        n = self.spp
        h = self._seed(dimension(purpose, at.depth), at)
        j = self.j[at.lane].long()
        stratum = permute_mod(j, n, self.units, h, self.mask, self.nx, self.ny)
        hj = hash32(h ^ (j.to(I32) * s32(0x9E3779B9)))   # the jitter: per sample, not per pixel
        jx = _unit(hj, self.dtype)
        if k == 1:
            return ((stratum.to(self.dtype) + jx) / n).clamp_max(1 - 2 ** -24)[:, None]
        jy = _unit(derive(hj, 5), self.dtype)
        sy = stratum // self.nx
        sx = stratum - sy * self.nx
        u = torch.stack([(sx.to(self.dtype) + jx) / self.nx, (sy.to(self.dtype) + jy) / self.ny], -1)
        return u.clamp_max(1 - 2 ** -24)
