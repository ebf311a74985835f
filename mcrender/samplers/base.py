"""The sampler contract and the dimension layout shared by every estimator.

A sampler hands out uniform numbers in [0, 1). Integrators and estimators ask for them by
*purpose* at a *slot*: which camera sample (lane) of the chunk each row belongs to, which copy
of it (several samples per point, `ShadingPoint.repeat`) and at which path depth. The purpose
and the depth fix the sample dimension, the same for every estimator, so that two estimators
compared in a study draw their light points, lobes and directions from the same pattern:

    dimension 0-1                camera: position in the pixel (2D)
    2 + PER_BOUNCE·depth + ...   per vertex: technique choice (1D, one-sample MIS),
                                 light choice (1D), light point (2D), BSDF lobe (1D),
                                 BSDF direction (2D), roulette (1D), branch lobe (1D) and
                                 branch direction (2D) of distribution ray tracing

A call without a purpose or slot (research code driving estimators by hand) gets numbers
from the sampler's independent stream; low-discrepancy samplers count such draws
(`unslotted`) and the render reports them, so a pattern silently lost is never a pattern
silently claimed.

Example:
    >>> s = SAMPLERS.get("sobol")(seed=1, stream=0)
    >>> s.start(pix, index, spp=64)                  # (n,) pixel and sample number per lane
    >>> u = s.next_2d(n, "camera", Slot.camera(n))   # (n, 2)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import torch
from torch import Tensor

from ..registry import SAMPLERS, Plugin  # noqa: F401  (SAMPLERS: re-exported)
from ..types import take
from . import splitmix

# offset of each purpose inside a vertex's block of dimensions, and its arity
PURPOSES = {"technique": (0, 1), "light_choice": (1, 1), "light_point": (2, 2), "lobe": (4, 1),
            "direction": (5, 2), "roulette": (7, 1), "branch_lobe": (8, 1), "branch_direction": (9, 2)}
PER_BOUNCE = 11
ONE_MINUS_EPS = 1 - 2 ** -24  # largest float32 below 1
CHUNK_NUMBERS = 1 << 40       # independent numbers of one chunk's stream (see Sampler.__init__)


def dimension(purpose: str, depth: int) -> int:
    """First sample dimension of `purpose` at vertex `depth` (the camera owns 0 and 1)."""
    if purpose == "camera":
        return 0
    return 2 + PER_BOUNCE * int(depth) + PURPOSES[purpose][0]


@dataclass(frozen=True)
class Slot:
    """Which camera sample each row serves. lane: (N,) row of the chunk's camera samples;
    copy: (N,) int64 copy number (0 for the first of several samples per point); depth: vertex."""

    lane: Tensor
    copy: Tensor
    depth: int = 0

    @staticmethod
    def camera(n: int, device="cpu") -> "Slot":
        lane = torch.arange(n, device=device)
        return Slot(lane, torch.zeros_like(lane), 0)

    @staticmethod
    def of(lane: Tensor, depth: int, copy: Optional[Tensor] = None) -> "Slot":
        return Slot(lane, torch.zeros_like(lane) if copy is None else copy, int(depth))

    def __len__(self) -> int:
        return self.lane.shape[0]

    def index(self, idx) -> "Slot":
        return Slot(take(self.lane, idx), take(self.copy, idx), self.depth)

    def repeat(self, k: int) -> "Slot":
        """Each row k times in a row, copies numbered apart: copy -> copy·k + r, r < k."""
        if k == 1:
            return self
        r = torch.arange(k, device=self.lane.device).repeat(len(self))
        return Slot(self.lane.repeat_interleave(k), self.copy.repeat_interleave(k) * k + r, self.depth)


def _mix(seed: int, stream: int) -> int:
    # splitmix64-style hash so neighbouring (seed, stream) pairs give unrelated generators
    x = (seed * 0x9E3779B97F4A7C15 + stream * 0xBF58476D1CE4E5B9 + 0x94D049BB133111EB) & (2**64 - 1)
    x ^= x >> 31
    x = (x * 0xBF58476D1CE4E5B9) & (2**64 - 1)
    x ^= x >> 27
    return x & (2**63 - 1)


class Sampler(Plugin):
    """Base sampler: an independent stream from (seed, stream), plus `start` for the chunk's
    lanes. Subclasses override `_draw(k, purpose, at)` for slotted draws.

    seed: the render's seed; stream: the chunk number (the independent stream of chunk k).
    """

    name = "sampler"

    def __init__(self, seed: int = 0, stream: int = 0, device="cpu", dtype=torch.float32):
        self.seed, self.stream = int(seed), int(stream)
        self.device = torch.device(device)
        self.dtype = dtype
        # independent numbers: SplitMix64 by position (mcrender.samplers.splitmix), one stream per
        # seed whose chunk k owns the numbers [k 2^40, (k + 1) 2^40): chunks never share a number
        self.stream_base = _mix(self.seed, 0)
        self.drawn = 0                        # independent numbers drawn so far by this chunk
        self.pix: Optional[Tensor] = None     # (n,) pixel of each lane of the chunk
        self.index: Optional[Tensor] = None   # (n,) sample number of each lane in its pixel
        self.spp = 1
        self.unslotted = 0                    # draws without purpose/slot (independent numbers)

    def start(self, pix: Tensor, index: Tensor, spp: int) -> "Sampler":
        """Tell the sampler the chunk's lanes: pixel and sample number (< spp) of each."""
        self.pix, self.index, self.spp = pix.to(self.device), index.to(self.device), int(spp)
        return self

    def describe(self) -> dict:
        return {"type": self.name}

    # -- the contract ----------------------------------------------------------------------
    def next_1d(self, n: int, purpose: Optional[str] = None, at: Optional[Slot] = None) -> Tensor:
        """(n,) uniforms for `purpose` at slot `at` (or from the independent stream)."""
        return self._next(n, 1, purpose, at)[:, 0]

    def next_2d(self, n: int, purpose: Optional[str] = None, at: Optional[Slot] = None) -> Tensor:
        """(n, 2) uniforms for `purpose` at slot `at` (or from the independent stream)."""
        return self._next(n, 2, purpose, at)

    def _next(self, n: int, k: int, purpose, at) -> Tensor:
        if purpose is None or at is None or self.pix is None or not self._slotted:
            if self._slotted:
                self.unslotted += n
            return self._independent(n, k)
        if len(at) != n:
            raise ValueError(f"sampler: slot of {len(at)} rows for a draw of {n}")
        if purpose != "camera" and PURPOSES[purpose][1] != k:
            raise ValueError(f"sampler: purpose {purpose!r} is {PURPOSES[purpose][1]}D, asked {k}D")
        return self._draw(k, purpose, at)

    _slotted = False  # subclasses with a pattern set True

    def _independent(self, n: int, k: int) -> Tensor:
        if self.drawn + n * k > CHUNK_NUMBERS:
            raise RuntimeError(f"sampler: chunk {self.stream} would draw more than 2^40 independent numbers "
                               "(the next chunk's): use smaller chunks")
        u = splitmix.uniform(self.stream_base, (self.stream << 40) + self.drawn, n, k, self.dtype, self.device)
        self.drawn += n * k
        # (float32 numbers end at 1 - 2^-24 already; other dtypes as before: a float64 number
        # above it would round to 1 in float32)
        return u if self.dtype == torch.float32 else u.clamp_max(ONE_MINUS_EPS)

    def _draw(self, k: int, purpose: str, at: Slot) -> Tensor:
        raise NotImplementedError


# -- integer hashing: int32 tensors, arithmetic modulo 2^32 ---------------------------------------
# torch's int32 multiply and add wrap modulo 2^32 on every device (two's complement), which is
# exactly the arithmetic the hashes and scrambles below are defined in; right shifts are masked
# so that they are logical. tests/samplers check every function against Python integers.
I32 = torch.int32


def s32(c: int) -> int:
    """A 32-bit constant as the signed int32 with the same bits."""
    c &= 0xFFFFFFFF
    return c - (1 << 32) if c >= 1 << 31 else c


def shr(x: Tensor, k: int) -> Tensor:
    """Logical right shift of int32 bit patterns."""
    return (x >> k) & ((1 << (32 - k)) - 1)


def hash32(x: Tensor) -> Tensor:
    """A 32-bit avalanche hash (xorshift-multiply rounds) of int32 tensors."""
    x = x ^ shr(x, 16)
    x = x * s32(0x7FEB352D)
    x = x ^ shr(x, 15)
    x = x * s32(0x846CA68B)
    return x ^ shr(x, 16)


def hash_int(x: int) -> int:
    """hash32 of a Python integer (same bits)."""
    x &= 0xFFFFFFFF
    x ^= x >> 16
    x = (x * 0x7FEB352D) & 0xFFFFFFFF
    x ^= x >> 15
    x = (x * 0x846CA68B) & 0xFFFFFFFF
    return x ^ (x >> 16)


def nested_scramble(r: Tensor, seed: Tensor) -> Tensor:
    """Hash-based nested uniform (Owen) scramble of bit-reversed 32-bit values (int32).

    In the reversed domain every step maps bit k to itself XOR a function of the bits below it
    (multiplication by an even constant, addition, multiplication by an odd number), so in the
    value domain each digit is permuted depending only on the digits above it: a nested
    scramble (Laine and Karras 2011; Burley 2020, "Practical hash-based Owen scrambling").
    """
    r = r ^ (r * s32(0x3D20ADEA))
    r = r + seed
    r = r * ((shr(seed, 16)) | 1)
    r = r ^ (r * s32(0x05526C56))
    return r ^ (r * s32(0x53A22864))


_REV16 = {}


def _rev16(device) -> Tensor:
    t = _REV16.get(device)
    if t is None:
        x = torch.arange(1 << 16, dtype=torch.int64)
        y = torch.zeros_like(x)
        for b in range(16):
            y |= ((x >> b) & 1) << (15 - b)
        t = _REV16[device] = y.to(I32).to(device)
    return t


def unit_from_reversed(r: Tensor, dtype=torch.float32) -> Tensor:
    """Bit-reversed 32-bit values -> the values' top 24 bits as uniforms in [0, 1)."""
    rev = _rev16(r.device)
    hi = rev[r & 0xFFFF]                    # value bits 31..16
    lo = rev[shr(r, 16) & 0xFF] >> 8        # value bits 15..8 (from reversed bits 16..23)
    return ((hi << 8) | lo).to(dtype) * (2.0 ** -24)


def log2_ceil(n: int) -> int:
    return max(0, math.ceil(math.log2(n))) if n > 1 else 0


def derive(h: Tensor, k: int) -> Tensor:
    """A further 32-bit seed from seed h (one xorshift-multiply round keyed by k)."""
    x = (h ^ s32(hash_int(0x51ED27 + k))) * s32(0x9E3779B1)
    return x ^ shr(x, 15)


class PatternSampler(Sampler):
    """Base of the samplers whose values depend on (seed, pixel, sample number, dimension,
    copy) only: a per-pixel key hashed once per chunk, a per-dimension seed per draw."""

    _slotted = True

    def start(self, pix, index, spp):
        super().start(pix, index, spp)
        self.base = hash32(self.pix.to(I32) ^ s32(hash_int(self.seed * 0x2545F491 + 0x1234567)))
        self.j = self.index.to(I32)  # sample number in the pixel
        return self

    def _seed(self, dim: int, at: Slot) -> Tensor:
        """(N,) 32-bit seed of dimension `dim` for the rows of slot `at`."""
        h = self.base[at.lane] ^ s32(hash_int(dim * 0x68E31DA4 + 0x5BD1E995))
        if at.copy is not None:
            h = h + at.copy.to(I32) * s32(0x9E3779B9)
        return hash32(h)

