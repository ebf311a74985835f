"""Pixel reconstruction filters (Mitsuba's `rfilter` plugins): box, tent, gaussian, mitchell,
lanczos, one registry (`mcrender.registry.FILTERS`).

A filter is separable, f(x, y) = f(x) f(y), with x, y in pixels from a pixel centre. The film
estimates each pixel j as the weighted mean

    I_j = Σ_i w_ij L_i / Σ_i w_ij,   w_ij = f(p_i - c_j)                          (splatting)

over the samples i at film positions p_i (uniform in their pixel), as Mitsuba's `hdrfilm`
does: every sample is added to each pixel its filter covers. The box filter (radius 1/2) keeps
each sample in its own pixel with weight 1. Filter importance sampling (`filter_sampling:
importance`) instead draws the offset p_i - c_j from |f| around the sample's own pixel centre
and adds the sample to that pixel only, with weight f / p (±∫|f| for these tabulated filters;
exactly 1 for the tent), and the pixel is the plain mean of w·L (E[w] = 1): pixels then hold
independent samples and the estimate stays unbiased for ∫ f L / ∫ f even where f < 0.

Example:
    >>> f = FILTERS.build("gaussian", {"stddev": 0.5})
    >>> f.radius
    2.0
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from .errors import ConfigError
from .registry import FILTERS, Param, Plugin

TABLE = 1024  # cells of the tabulated |f| used by filter importance sampling


class ReconstructionFilter(Plugin):
    """Base: `radius` (pixels) and the 1D profile `eval(x)`, (N,) -> (N,)."""

    radius: float = 0.5
    name = "rfilter"

    def eval(self, x: Tensor) -> Tensor:
        raise NotImplementedError

    @property
    def is_box(self) -> bool:
        return False

    def footprint(self) -> int:
        """Pixels a sample reaches along one axis: offsets -k..k around its own pixel."""
        return int(math.ceil(self.radius - 0.5 + 1e-9))

    def describe(self) -> dict:
        return {"type": self.name, "radius": self.radius,
                **{p.name: getattr(self, p.name) for p in self.parameters}}

    # -- importance sampling of |f| ----------------------------------------------------------
    def _table(self, device, dtype):
        key = (str(device), dtype)
        cache = self.__dict__.setdefault("_tables", {})
        if key not in cache:
            r = self.radius
            edges = torch.linspace(-r, r, TABLE + 1, dtype=torch.float64)
            # cell masses by a 16-point midpoint rule inside each cell: exact enough for a pdf
            sub = edges[:-1, None] + (torch.arange(16, dtype=torch.float64) + 0.5) / 16 * (2 * r / TABLE)
            mass = self.eval(sub.reshape(-1)).abs().reshape(TABLE, 16).mean(1) * (2 * r / TABLE)
            cdf = torch.cat([mass.new_zeros(1), mass.cumsum(0)])
            total = float(cdf[-1])
            signed = float((self.eval(sub.reshape(-1)).reshape(TABLE, 16).mean(1) * (2 * r / TABLE)).sum())
            cache[key] = ((cdf / total).to(device, dtype), edges.to(device, dtype), total, signed)
        return cache[key]

    def sample(self, u: Tensor):
        """Offsets from the pixel centre distributed as the tabulated |f| (piecewise constant),
        and the weight f(x) / p(x) / ∫f (1 for a non-negative filter sampled exactly).

        u: (N,) in [0, 1) -> x (N,), weight (N,)."""
        cdf, edges, total, signed = self._table(u.device, torch.float64)
        ud = u.to(torch.float64)
        i = (torch.searchsorted(cdf, ud, right=True) - 1).clamp(0, TABLE - 1)
        lo, hi = cdf[i], cdf[i + 1]
        t = ((ud - lo) / (hi - lo).clamp_min(1e-300)).clamp(0, 1)
        cell = edges[1] - edges[0]
        x = edges[i] + t * cell
        pdf = (hi - lo) / cell  # density of x, normalised over [-r, r]
        w = self.eval(x) / (pdf * signed).clamp_min(1e-300)
        return x.to(u.dtype), w.to(u.dtype)


@FILTERS.register
class BoxFilter(ReconstructionFilter):
    """Each sample in its own pixel, weight 1 (radius 1/2)."""

    name = "box"
    parameters = ()
    radius = 0.5

    @property
    def is_box(self) -> bool:
        return True

    def eval(self, x):
        return (x.abs() <= 0.5).to(x.dtype)

    def sample(self, u):
        return u - 0.5, torch.ones_like(u)


@FILTERS.register
class TentFilter(ReconstructionFilter):
    """f(x) = max(0, 1 - |x| / r) (Mitsuba's `tent`, radius 1 by default)."""

    name = "tent"
    parameters = (Param("radius", "float", 1.0, 1e-3, 16.0, doc="pixels"),)

    def __init__(self, radius=1.0):
        self.radius = float(radius)

    def eval(self, x):
        return (1 - x.abs() / self.radius).clamp_min(0)

    def sample(self, u):
        # the tent's CDF inverted exactly: weight 1
        r = self.radius
        a = torch.sqrt((2 * u).clamp_min(0)) - 1
        b = 1 - torch.sqrt((2 - 2 * u).clamp_min(0))
        return r * torch.where(u < 0.5, a, b), torch.ones_like(u)


@FILTERS.register
class GaussianFilter(ReconstructionFilter):
    """f(x) = max(0, exp(-x²/(2σ²)) - exp(-r²/(2σ²))), r = 4σ (Mitsuba's `gaussian`, its
    default filter: σ = 0.5 pixel)."""

    name = "gaussian"
    parameters = (Param("stddev", "float", 0.5, 1e-3, 4.0, doc="standard deviation in pixels"),)

    def __init__(self, stddev=0.5):
        self.stddev = float(stddev)
        self.radius = 4 * self.stddev

    def eval(self, x):
        a = -1 / (2 * self.stddev ** 2)
        return ((a * x * x).exp() - math.exp(a * self.radius ** 2)).clamp_min(0)


@FILTERS.register
class MitchellFilter(ReconstructionFilter):
    """Mitchell-Netravali cubic, B = C = 1/3 by default, radius 2 (Mitsuba's `mitchell`);
    negative lobes."""

    name = "mitchell"
    parameters = (Param("B", "float", 1 / 3, 0.0, 1.0), Param("C", "float", 1 / 3, 0.0, 1.0))
    radius = 2.0

    def __init__(self, B=1 / 3, C=1 / 3):
        self.B, self.C = float(B), float(C)

    def eval(self, x):
        B, C = self.B, self.C
        x = (x * (2 / self.radius)).abs()  # the cubic's support is |x| < 2
        x2, x3 = x * x, x * x * x
        inner = ((12 - 9 * B - 6 * C) * x3 + (-18 + 12 * B + 6 * C) * x2 + (6 - 2 * B)) / 6
        outer = ((-B - 6 * C) * x3 + (6 * B + 30 * C) * x2 + (-12 * B - 48 * C) * x + (8 * B + 24 * C)) / 6
        return torch.where(x < 1, inner, torch.where(x < 2, outer, torch.zeros_like(x)))


@FILTERS.register
class LanczosFilter(ReconstructionFilter):
    """Windowed sinc, sinc(x) sinc(x / lobes) for |x| < lobes (Mitsuba's `lanczos`, 3 lobes);
    negative lobes."""

    name = "lanczos"
    parameters = (Param("lobes", "int", 3, 1, 16),)

    def __init__(self, lobes=3):
        self.lobes = int(lobes)
        self.radius = float(self.lobes)

    def eval(self, x):
        ax = x.abs()
        s = torch.sinc(x) * torch.sinc(x / self.lobes)  # torch.sinc(x) = sin(πx) / (πx)
        return torch.where(ax < self.radius, s, torch.zeros_like(x))


FILTER_SAMPLING = ("splat", "importance")


def make_filter(spec, where=None, key="filter") -> ReconstructionFilter:
    """A filter from a name, {type: name, **params}, a filter or None (box)."""
    if spec is None:
        return BoxFilter()
    if isinstance(spec, ReconstructionFilter):
        return spec
    if isinstance(spec, str):
        spec = {"type": spec}
    if not isinstance(spec, dict) or "type" not in spec:
        raise ConfigError(f"a filter is a name or a mapping with 'type' ({', '.join(FILTERS)}), got {spec!r}",
                          where, key)
    return FILTERS.build(spec["type"], {k: v for k, v in spec.items() if k != "type"}, where, key)


def window_width(rfilter: ReconstructionFilter) -> int:
    """m = ceil(2r): the pixels a splatted sample can reach along one axis (see splat_window)."""
    return max(1, int(math.ceil(2 * rfilter.radius - 1e-9)))


def splat_axes(rfilter: ReconstructionFilter, pos: Tensor, width: int, height: int):
    """The separable half of `splat_window`: per sample and axis, the window's candidate
    columns (x) and rows (y) and the filter's value at each.

    pos: (N, 2) film positions; width, height: ints or 0-d int64 tensors (see splat_window).
    Returns (cand (N, 2, m) int64, unclamped: the image's edge clamps them where they are used;
    f (N, 2, m) float64, 0 outside the image and at a repeated candidate; own (N, 2) int64, the
    sample's own pixel). A target (b, a) of the window is pixel (cand[1, b], cand[0, a]) with
    weight f[1, b] f[0, a] and slot (cand[1, b] - own[1] + k) (2k+1) + (cand[0, a] - own[0] + k).
    """
    k = rfilter.footprint()
    m = window_width(rfilter)
    offs = torch.arange(m, device=pos.device)
    pd = pos.double()
    own = torch.floor(pd).long()                                         # (N, 2) the sample's pixel
    start = torch.floor(pd - (rfilter.radius + 0.5)).long() + 1
    # the window stays inside the ±k slots; it can pass own + k only where
    # floor(x - r - 1/2) + m > floor(x) + k for some x (largest as the fraction of x -> 1):
    # there the last candidates are clamped onto own + k, and the repeat is counted once
    clamp = math.floor(0.5 - rfilter.radius - 1e-9) + m > k
    start = torch.maximum(start, own - k)
    cand = torch.minimum(start[:, :, None] + offs, own[:, :, None] + k)  # (N, 2, m) columns, rows
    size = (torch.stack([width, height]) if torch.is_tensor(width) else
            torch.tensor([width, height]).to(pos.device, non_blocking=True))[None, :, None]
    inside = (cand >= 0) & (cand < size)
    f = rfilter.eval(pd[:, :, None] - (cand.double() + 0.5)) * inside
    if clamp:  # (the clamp repeats the last candidate at the window edge: count it once)
        f = torch.where(torch.cat([torch.ones_like(cand[..., :1], dtype=torch.bool),
                                   cand[..., 1:] != cand[..., :-1]], -1), f, torch.zeros_like(f))
    return cand, f, own


def splat_window(rfilter: ReconstructionFilter, pos: Tensor, width: int, height: int):
    """The pixels a splatted sample can reach, as a fixed window per sample (no compaction).

    Along one axis the pixels whose centre lies within the filter's radius of x are the integers
    in (x - r - 1/2, x + r - 1/2): at most m = ceil(2r) of them, starting at floor(x - r - 1/2) + 1
    (2 for the tent, where the old ±footprint window held 3). Candidates outside the image get
    weight 0 (their pixel index is clamped), so every row has m² targets and sums over them
    need no masks. (The window is the product of its two axes, `splat_axes`.)

    pos: (N, 2) film positions in pixels (x right, y down; pixel (i, j) covers [i, i+1) x [j, j+1)).
    width, height: ints, or tensors (0-d, int64) where a fused stage takes the film size as an
    input rather than baking it in.
    Returns (pix (N, m²) int64, weight (N, m²) float64, slot (N, m²) int64), slot in
    [0, (2k+1)²) the target's offset from the sample's own pixel, (dy + k) (2k+1) + (dx + k),
    k = rfilter.footprint().

    Example:
        >>> pix, w, slot = splat_window(TentFilter(), torch.tensor([[4.3, 3.6]]), 9, 7)
        >>> pix.shape, float(w.sum())   # 2 x 2 pixels; the tent's weights sum to 1 here
        (torch.Size([1, 4]), 1.0)
    """
    k = rfilter.footprint()
    cand, f, own = splat_axes(rfilter, pos, width, height)
    m = cand.shape[-1]
    N = pos.shape[0]
    w = (f[:, 1, :, None] * f[:, 0, None, :]).reshape(N, m * m)          # f(y - cy) f(x - cx)
    if torch.is_tensor(width):
        ix, iy = torch.minimum(cand[:, 0].clamp_min(0), width - 1), torch.minimum(cand[:, 1].clamp_min(0), height - 1)
    else:
        ix, iy = cand[:, 0].clamp(0, width - 1), cand[:, 1].clamp(0, height - 1)
    pix = (iy[:, :, None] * width + ix[:, None, :]).reshape(N, m * m)
    d = cand - own[:, :, None] + k                                        # (N, 2, m) offsets + k
    slot = (d[:, 1, :, None] * (2 * k + 1) + d[:, 0, None, :]).reshape(N, m * m)
    return pix, w, slot


def splat_targets(rfilter: ReconstructionFilter, pos: Tensor, width: int, height: int):
    """Pixels and weights of samples splatted by `rfilter`, only the non-zero pairs.

    pos: (N, 2) film positions in pixels (see `splat_window`).
    Returns (pix (M,), weight (M,), sample (M,), slot (M,)): every (pixel, sample) pair inside
    the image with a non-zero weight f(x - cx) f(y - cy); slot in [0, (2k+1)²) is the target's
    offset from the sample's own pixel, (dy + k) (2k+1) + (dx + k)."""
    pix, w, slot = splat_window(rfilter, pos, width, height)
    nz = (w != 0).flatten().nonzero()[:, 0]
    K = w.shape[1]
    return pix.flatten()[nz], w.flatten()[nz], nz // K, slot.flatten()[nz]
