"""Uniform numbers by position: SplitMix64 (Steele, Lea and Flood 2014, the generator of Java's
SplittableRandom) evaluated at any index, so a batch of them is one parallel pass.

The i-th number of a stream with base b is the top bits of mix(b + i γ), where γ is the odd
Weyl increment 0x9E3779B97F4A7C15 and mix SplitMix64's finaliser (two xor-shift-multiply
rounds and a last xor-shift, a bijection of 64-bit words): float32 numbers keep 24 bits, float64
ones 53, so every number lies in [0, 1 - 2^-24] (float32) or [0, 1 - 2^-53]. The numbers of a
stream are those SplitMix64 returns in turn from state b.

Why not torch's generator: its CPU `rand` is one Mersenne-Twister thread (2.8 ns a number
measured here, the other core idle), and a batch of draws cannot be computed out of order. Here
the value of every number depends on its index alone, so a pass splits over threads and gives
the same bits on 1 or 2 threads and on every device.

On the CPU one native loop (mcrender.native) writes them; elsewhere, or where the loop does not
build, the same arithmetic in torch's int64 ops (which wrap modulo 2^64 on every device, and
whose right shifts are masked to be logical), bit for bit the same (tested).

    >>> u = uniform(base=12345, start=0, n=4, k=2)     # (4, 2) float32, row-major in the index
    >>> v = uniform(base=12345, start=2, n=1, k=2)     # the same numbers as u[1]

    MCRENDER_RNG_NATIVE=0    torch's int64 ops on the CPU too
"""
from __future__ import annotations

import ctypes
from typing import Optional

import torch
from torch import Tensor

from ..native import load_loop

GAMMA = 0x9E3779B97F4A7C15  # Weyl increment (odd: b + i γ visits every word once in 2^64 steps)
M1, M2 = 0xBF58476D1CE4E5B9, 0x94D049BB133111EB  # the finaliser's multipliers
MASK64 = (1 << 64) - 1

_SOURCE = r"""
#include <stdint.h>
/* numbers start .. start + n - 1 of the stream with base b: float32 (24 bits) into f, or float64
   (53 bits) into d (the other NULL); the index alone decides each number: any split of the
   range over threads writes the same bits */
void mc_uniform(uint64_t b, uint64_t start, int64_t n, float* f, double* d, int nthreads) {
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t i = 0; i < n; ++i) {
    uint64_t z = b + (start + (uint64_t)i) * 0x9E3779B97F4A7C15ull;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    z ^= z >> 31;
    if (f) f[i] = (float)(z >> 40) * 0x1p-24f;
    else d[i] = (double)(z >> 11) * 0x1p-53;
  }
}
"""

_state: dict = {}
PARALLEL_MIN = 1 << 14  # numbers below which one thread is faster than waking the others


def _declare(lib) -> None:
    lib.mc_uniform.argtypes = [ctypes.c_uint64, ctypes.c_uint64, ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p,
                               ctypes.c_int]
    lib.mc_uniform.restype = None


def load():
    """The loop's library, or None where it is off or does not build (`reason()` says why)."""
    return load_loop(_state, _SOURCE, "splitmix", "MCRENDER_RNG_NATIVE", _declare)


def reason() -> Optional[str]:
    """Why the loop is not used (None when it is)."""
    load()
    return _state["reason"]


def _signed(c: int) -> int:
    """A 64-bit word as the int64 with the same bits."""
    c &= MASK64
    return c - (1 << 64) if c >= 1 << 63 else c


def _lsr(z: Tensor, k: int) -> Tensor:
    """Logical right shift of int64 words (torch's >> is arithmetic)."""
    return (z >> k) & ((1 << (64 - k)) - 1)


def uniform_torch(base: int, start: int, count: int, dtype=torch.float32, device="cpu") -> Tensor:
    """(count,) numbers start.. of the stream `base` in torch's int64 ops (any device)."""
    i = torch.arange(count, dtype=torch.int64, device=device)
    z = (i + _signed(start)) * _signed(GAMMA) + _signed(base)   # (wraps modulo 2^64)
    z = (z ^ _lsr(z, 30)) * _signed(M1)
    z = (z ^ _lsr(z, 27)) * _signed(M2)
    z = z ^ _lsr(z, 31)
    if dtype == torch.float64:
        return _lsr(z, 11).to(torch.float64) * 2.0 ** -53
    return (_lsr(z, 40).to(torch.float32) * 2.0 ** -24).to(dtype)


def uniform(base: int, start: int, n: int, k: int, dtype=torch.float32, device="cpu") -> Tensor:
    """(n, k) uniforms: numbers start .. start + n k - 1 of the stream `base`, row-major (row r,
    column c is number start + r k + c). float32 and float64 are computed as such; other float
    dtypes are rounded from float32 (half precision can round up to 1)."""
    device = torch.device(device)
    count = n * k
    lib = load() if device.type == "cpu" and dtype in (torch.float32, torch.float64) else None
    if lib is None:
        return uniform_torch(base, start, count, dtype, device).view(n, k)
    out = torch.empty(n, k, dtype=dtype)
    threads = max(1, torch.get_num_threads()) if count >= PARALLEL_MIN else 1
    p = out.data_ptr() if count else None
    lib.mc_uniform(base & MASK64, start & MASK64, count, p if dtype == torch.float32 else None,
                   p if dtype == torch.float64 else None, threads)
    return out
