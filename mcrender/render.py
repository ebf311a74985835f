"""The rendering loop: chunked over pixel samples, deterministic for a seed on a device.

Sample s of the S = H·W·spp samples goes to pixel s mod (H·W), as its sample number s div (H·W)
(so every chunk is a partial pass over the image). Chunk k's sampler is built from (seed, k)
and told each lane's pixel and sample number: the independent sampler draws from one stream per
chunk, so its result does not depend on how many chunks run in one call (resuming is exact) as
long as `chunk_size` stays the same; stratified and Sobol values depend on (seed, pixel, sample
number, dimension) only, so their images are the same for every chunk size (with a splatting
filter to the rounding of the film's float64 sums, which a chunk adds in the order of its
samples' own rows). Non-finite samples are counted (by cause, see LiStats) and dropped,
never splatted; they still count in the pixel's sample number, so a dropped sample weighs as 0.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import Optional

import torch
from torch import Tensor

from . import collector, fused, malloc, threads
from .errors import ConfigError, McRenderError, NumericalError
from .film import Accumulator, ChunkResult, FilmSpec, TailStats, pixel_runs
from .integrators import Integrator, LiStats, make_integrator
from .samplers import make_sampler, sampler_spec
from .samplers.base import Slot
from .vecmath import nonfinite_rows

# Camera samples per chunk. Each chunk pays the render loop's fixed costs once per depth (~20
# stage and native calls, their Python and eager bookkeeping), and a larger one spends them over
# more rows: 2^20 against 2^18, 64 spp, compiled, alternated in one process (2-core EPYC,
# 2026-12-25): Cornell box median 1.59 against 1.85 s, Veach scene 1.28 against 1.36 s, eager
# Cornell 5.75 against 7.44 s; ~0.4 GB more resident (compiled Cornell 785 against 393 MB
# peak). Gradients keep 2^18 (mcrender.diff.GRAD_CHUNK: a chunk's autograd graph holds its
# intermediates).
DEFAULT_CHUNK = 1 << 20


@dataclass
class RenderResult:
    """image: (H, W, 3) mean radiance; second_moment: (H, W, 3) mean of squares (or None);
    spp, seconds, samples, invalid (dropped non-finite samples)."""

    image: Tensor
    second_moment: Optional[Tensor]
    spp: int
    seconds: float
    samples: int
    invalid: int
    integrator: dict = field(default_factory=dict)
    seed: int = 0
    interrupted: bool = False  # True if Ctrl-C stopped the render: image holds the finished samples
    rays_per_depth: list = field(default_factory=list)  # rays traced at each depth, all chunks
    discarded: dict = field(default_factory=dict)  # cause -> values zeroed or dropped by guards
    tails: dict = field(default_factory=dict)  # max_sample, top_fraction, variance_halves, settled
    sampler: dict = field(default_factory=dict)  # {type, ..., unslotted: draws outside the pattern}
    threads: dict = field(default_factory=dict)  # CPU threads used: {policy, cores, max, min, changes}
    variance: Optional[Tensor] = None  # (H, W, 3) variance of each pixel's estimate (variance_of_mean forms it)
    rfilter: dict = field(default_factory=dict)  # the reconstruction filter: {type, radius, ...}
    film: Optional[Accumulator] = field(default=None, repr=False)  # the film's sums (for gradients)
    compile: dict = field(default_factory=dict)  # fused stages: {mode, active, compile_s, graphs, calls}

    @property
    def rays_per_sample(self) -> float:
        return sum(self.rays_per_depth) / max(self.samples, 1)

    def variance_of_mean(self) -> Optional[Tensor]:
        """Per-pixel variance of the pixel estimate, (H, W, 3): the unbiased sample variance of
        the pixel's samples over spp, s² / spp. Exact in expectation for the independent sampler;
        for stratified and Sobol samples (not independent) it is the variance an independent
        render would have (their own is usually lower: measure it over seeds). With a splatting
        filter: the delta-method variance of the weighted pixel mean (see mcrender.film)."""
        if self.variance is not None:
            return self.variance
        if self.film is not None and self.film.sum2 is not None:  # (formed on first use: a render
            # that is not asked for it does not pay for it, ~25 ms for the Veach scene's tent film)
            self.variance = self.film.variance_of_mean(*self.image.shape[:2])
            return self.variance
        if self.second_moment is None:
            return None
        var = (self.second_moment - self.image.detach() ** 2).clamp_min(0) * self.spp / max(self.spp - 1, 1)
        return var / self.spp

    def relative_variance(self) -> Optional[Tensor]:
        """Per-pixel variance of the estimate over its squared mean, (H, W, 3) (pbrt-v4's
        relvariance layer); 0 where the mean is 0."""
        v = self.variance_of_mean()
        if v is None:
            return None
        m2 = self.image.detach() ** 2
        return torch.where(m2 > 0, v / torch.where(m2 > 0, m2, torch.ones_like(m2)), torch.zeros_like(v))


def check_estimator(scene, integ) -> None:
    """Refuse, before any work, an estimator the scene's emitters cannot serve unbiased (an
    MIS-compensated environment map needs BSDF sampling combined by MIS)."""
    env = getattr(scene, "environment", None)
    cfg = getattr(integ, "estimator", None)
    if env is None or cfg is None or not hasattr(env, "check_estimator") or cfg.light is None:
        return
    env.check_estimator(cfg.direction is not None and cfg.heuristic is not None and cfg.n_dir > 0, scene.source)


def _needs_graph(scene) -> bool:
    from .params import scene_parameters
    return torch.is_grad_enabled() and any(t.requires_grad for t in scene_parameters(scene).values())


def chunk_range(scene, spp: int, chunk_size: int, k: int):
    """Sample indices [s0, s1) of chunk k."""
    P = scene.camera.width * scene.camera.height
    return k * chunk_size, min((k + 1) * chunk_size, P * spp)


def render_chunk(scene, integrator, spp: int, seed: int, chunk_size: int, k: int,
                 strict: bool = False, sampler=None) -> ChunkResult:
    """Radiance of the samples of chunk k. Non-finite samples are zeroed and counted (`invalid`);
    those whose non-finite value no integrator guard identified are counted as 'radiance@final'.
    strict: raise NumericalError at the first non-finite value instead. sampler: a name or
    spec (default: the scene's)."""
    cam = scene.camera
    P = cam.width * cam.height
    s0, s1 = chunk_range(scene, spp, chunk_size, k)
    dev = scene.device
    pix, number = chunk_pixels(s0, s1, P, dev)
    smp = make_sampler(scene.sampler if sampler is None else sampler, seed, k, dev).start(pix, number, spp)
    u = smp.next_2d(s1 - s0, "camera", Slot.camera(s1 - s0, dev))
    jitter, weight = film_jitter(cam, u)
    rays = cam.sample_rays(pix, jitter)
    stats = LiStats(strict=strict, pixel=pix, material_names=list(getattr(scene, "bsdf_names", ())))
    L, stats = integrator.Li(scene, rays, smp, stats=stats)
    stats.unslotted = smp.unslotted
    bad = nonfinite_rows(L)
    invalid = int(bad.sum())
    if invalid:
        unexplained = bad if stats.flagged is None else bad & (stats.flagged == 0)
        n_unexplained = int(unexplained.sum())
        if n_unexplained:
            if strict:
                i = int(unexplained.nonzero()[0, 0])
                raise NumericalError(f"non-finite radiance from integrator '{integrator.name}': pixel {int(pix[i])}")
            stats.discarded["radiance@final"] = stats.discarded.get("radiance@final", 0) + n_unexplained
        L = torch.where(bad[:, None], torch.zeros_like(L), L)
    if weight is not None:  # filter importance sampling: the sample is w·L (E[w] = 1)
        L = L * weight[:, None].to(L.dtype)
    pos = None
    if FilmSpec.of(cam) is not None:  # film position of each sample (splatting filters)
        pos = _pixel_xy(s0, s1, cam.width, cam.height, dev, jitter.dtype) + jitter
    return ChunkResult(pix, L, invalid, stats, pos, first=s0)


def chunk_pixels(s0: int, s1: int, P: int, device):
    """(pixel, sample number) of samples s0 <= s < s1: (s mod P, s div P), each (n,) int64,
    built from the chunk's runs of consecutive pixels (film.pixel_runs): aranges and constants, no
    integer division of every sample (~1.5 ns each on the CPU: 0.5 ms a 2^18-sample chunk).

    >>> chunk_pixels(3, 7, 4, "cpu")
    (tensor([3, 0, 1, 2]), tensor([0, 1, 1, 1]))
    """
    runs = pixel_runs(s0, s1 - s0, P)
    if not runs:
        return torch.zeros(0, dtype=torch.int64, device=device), torch.zeros(0, dtype=torch.int64, device=device)
    pix = [torch.arange(p, p + m, device=device) for _, p, m in runs]
    num = [torch.full((m,), (s0 + i) // P, dtype=torch.int64, device=device) for i, _, m in runs]
    return (pix[0], num[0]) if len(runs) == 1 else (torch.cat(pix), torch.cat(num))


_XY: dict = {}  # (width, height, device, dtype) -> (P, 2) pixel coordinates (x, y) of the film


def _pixel_xy(s0: int, s1: int, W: int, H: int, device, dtype) -> Tensor:
    """(n, 2) (x, y) of the pixels of samples s0 <= s < s1 (slices of a per-film table)."""
    key = (W, H, str(device), dtype)
    xy = _XY.get(key)
    if xy is None:
        i = torch.arange(W * H, device=device)
        xy = _XY[key] = torch.stack([(i % W).to(dtype), (i // W).to(dtype)], -1)
        if len(_XY) > 2:  # (two films at most: 8 bytes a pixel each; the oldest goes)
            _XY.pop(next(iter(_XY)))
    runs = pixel_runs(s0, s1 - s0, W * H)
    parts = [xy[p:p + m] for _, p, m in runs]
    return parts[0] if len(parts) == 1 else torch.cat(parts) if parts else xy[:0]


def film_jitter(cam, u: Tensor):
    """Offsets of the camera samples inside their pixel, (n, 2), and their filter weights.

    Box filter and splatting: u itself (uniform in the pixel), weights None. Filter importance
    sampling: offsets drawn from the filter around the pixel centre (they may leave the pixel),
    with weight f/p per sample, E[w] = 1 (see mcrender.filters): the pixel estimate is the
    plain mean of w·L, unbiased for ∫ f L / ∫ f even where f < 0."""
    if cam.rfilter.is_box or cam.filter_sampling == "splat":
        return u, None
    ox, wx = cam.rfilter.sample(u[:, 0])
    oy, wy = cam.rfilter.sample(u[:, 1])
    return torch.stack([ox, oy], -1) + 0.5, wx * wy


def render_chunks(scene, integrator, spp: int, seed: int, chunk_size: int, chunks, acc: Accumulator,
                  progress=None, strict: bool = False, tails: Optional[TailStats] = None,
                  sampler=None) -> Accumulator:
    """Accumulate the given chunk indices into `acc` (and return it)."""
    for k in chunks:
        s0, s1 = chunk_range(scene, spp, chunk_size, k)
        if s0 >= s1:
            continue
        c = render_chunk(scene, integrator, spp, seed, chunk_size, k, strict, sampler)
        acc.add(c)
        if tails is not None:
            tails.add(c.L)
        if progress is not None:
            progress.update(s1 - s0)
    return acc


def effective_chunk(integrator, chunk_size: int) -> int:
    """Camera samples per chunk so that rays alive at once stay near chunk_size (branching DRT)."""
    return max(1, chunk_size // integrator.rays_per_sample_bound())


def num_chunks(scene, spp: int, chunk_size: int) -> int:
    return math.ceil(scene.camera.width * scene.camera.height * spp / chunk_size)


def render(scene, integrator=None, spp: Optional[int] = None, seed: int = 0, chunk_size: int = DEFAULT_CHUNK,
           moments: bool = True, progress: Optional[bool] = None, strict: bool = False,
           sampler=None) -> RenderResult:
    """Render the scene's camera view; returns linear RGB (H, W, 3) in a RenderResult.

    integrator: an Integrator, a name ('path', 'direct', 'distribution') or a config mapping;
    defaults to the scene's. With parameters that require grad (and grad enabled) the image
    carries an autograd graph over all chunks; see `mcrender.diff.render_grad` for the
    memory-bounded backward. strict: raise NumericalError (naming pixel, depth, technique and
    material) at the first non-finite value instead of dropping and counting it. sampler: a
    name ('independent', 'stratified', 'sobol') or {type: ...}; defaults to the scene's.

    Example:
        >>> res = render(scene, "path", spp=16, seed=1)
        >>> res.image.shape
        torch.Size([256, 256, 3])
    """
    if scene.camera is None:
        raise McRenderError(f"{scene.source}: scene has no camera")
    integ: Integrator = make_integrator(integrator if integrator is not None else scene.integrator)
    check_estimator(scene, integ)
    spp = int(spp or scene.spp)
    if spp < 1:
        raise ConfigError(f"spp must be >= 1, got {spp}")
    smp = sampler_spec(scene.sampler if sampler is None else sampler, None, "sampler")
    chunk_size = effective_chunk(integ, chunk_size)
    cam = scene.camera
    P = cam.width * cam.height
    n_chunks = num_chunks(scene, spp, chunk_size)
    bar = None
    if progress or (progress is None and sys.stderr.isatty()):
        from tqdm import tqdm
        bar = tqdm(total=P * spp, unit="spl", unit_scale=True, leave=False)
    t0 = time.perf_counter()
    ctx = torch.enable_grad() if _needs_graph(scene) else torch.no_grad()
    acc = Accumulator(P, scene.device, moments, FilmSpec.of(cam))
    tails = TailStats(P * spp, scene.device)
    interrupted = False
    threads.start_render()
    malloc.keep_freed_memory()  # (once per process: stage outputs reuse freed pages, mcrender.malloc)
    scene.prepare()
    needs_grad = _needs_graph(scene)
    compiled = fused.decide(P * spp, needs_grad, warm=not needs_grad and fused.is_warm(scene, integ, strict))
    fused.reset_report()
    with ctx, fused.active(compiled, fixed_scene=True):
        try:
            threads.hold(compiled and fused.holds_threads())
            for k in range(n_chunks):
                render_chunks(scene, integ, spp, seed, chunk_size, [k], acc, bar, strict, tails, smp)
        except KeyboardInterrupt:  # keep the finished chunks: a long render never loses its work
            interrupted = True
        finally:
            threads.hold(False)
        if not interrupted:
            fused.note_render(scene, integ, strict)
        compile_report = fused.report()
    if scene.device.type == "cuda":
        torch.cuda.synchronize()
    dt = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    h, w = cam.height, cam.width
    return RenderResult(acc.mean(h, w), acc.second_moment(h, w), spp, dt, acc.samples, acc.invalid,
                        integ.describe(), seed, interrupted, acc.rays_per_depth, dict(acc.discarded),
                        tails.summary(), {**smp, "unslotted": acc.unslotted}, threads.report(),
                        None, cam.rfilter.describe(), acc, compile_report)


collector.freeze_imports()  # (the imports' objects off the cyclic collector: mcrender.collector)
