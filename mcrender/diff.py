"""Memory-bounded gradients of rendered images.

`render_grad` renders in two passes with identical random numbers: a primal pass without a graph
gives the image and dLoss/dImage; a second pass re-renders chunk by chunk with autograd and
back-propagates each chunk's contribution <dLoss/dImage, Image_chunk> at once, so peak memory
is that of one chunk, not of spp x depth. The result equals differentiating the full graph.

The gradient estimator is unbiased for *interior* derivatives: sampling decisions (directions,
light points, Russian-roulette survival, MIS weights, lobe choices) are detached and every value
(BSDF, emission, geometry terms) is re-evaluated with autograd and divided by detached pdfs.
Derivatives caused by moving visibility edges (silhouettes, shadow boundaries) are not included;
that needs edge sampling or reparametrization, a separate matter. For vertex positions this
means: gradients are right where the integration domain moves with the parameter (area
sampling of lights: light points are barycentric on the light), but an estimator that samples
world directions (BSDF, uniform, cosine) misses the term from the emitter's silhouette moving
across directions as the shading point moves (tests/test_diff.py demonstrates both).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import torch
from torch import Tensor

from .integrators import make_integrator
from .params import scene_parameters
from .render import effective_chunk, num_chunks, render, render_chunk

GRAD_CHUNK = 1 << 18  # camera samples per chunk of a gradient render: each chunk's autograd
                      # graph holds its intermediates until its backward pass, so its memory
                      # grows with the chunk (the forward renders' 2^20 would take ~4x as much)


@dataclass
class GradResult:
    loss: float
    image: Tensor  # (H, W, 3) primal image (no graph)
    seconds: float
    grads: dict  # parameter name -> gradient tensor (also accumulated into .grad)
    invalid: int = 0  # primal samples dropped as non-finite
    discarded: dict = field(default_factory=dict)  # cause@depth -> values dropped by guards (primal)
    nonfinite_grads: list = field(default_factory=list)  # parameters whose gradient is not finite


def render_grad(scene, loss_fn: Callable[[Tensor], Tensor], integrator=None, spp: Optional[int] = None,
                seed: int = 0, chunk_size: int = GRAD_CHUNK, sampler=None) -> GradResult:
    """Render, evaluate loss_fn(image), and accumulate d loss / d parameter into each scene
    parameter that requires grad (`.grad`, like loss.backward()), chunk by chunk.

    chunk_size defaults to GRAD_CHUNK (2^18), not render()'s DEFAULT_CHUNK (2^20): with the
    independent sampler a chunk's random streams follow the chunk size, so a finite-difference
    check against render() passes the same chunk_size to both.

    Example:
        >>> p = scene.params; p["red.reflectance"].requires_grad_()
        >>> r = render_grad(scene, lambda img: ((img - ref) ** 2).mean(), "path", spp=4)
        >>> p["red.reflectance"].grad
    """
    integ = make_integrator(integrator if integrator is not None else scene.integrator)
    spp = int(spp or scene.spp)
    t0 = time.perf_counter()
    with torch.no_grad():
        res = render(scene, integ, spp, seed, chunk_size, sampler=sampler)  # (chunking as below)
    primal = res.image
    chunk_size = effective_chunk(integ, chunk_size)  # the chunks render() used
    img = primal.clone().requires_grad_(True)
    loss = loss_fn(img)
    g_img, = torch.autograd.grad(loss, img)
    g_flat = g_img.reshape(-1, 3)
    params = {k: v for k, v in scene_parameters(scene).items() if v.requires_grad}
    for k in range(num_chunks(scene, spp, chunk_size)):
        with torch.enable_grad():
            scene.prepare()  # fresh soup graph per chunk when vertices are differentiable
            chunk = render_chunk(scene, integ, spp, seed, chunk_size, k, sampler=sampler)
            contrib = (chunk.L * res.film.sample_coefficients(chunk, g_flat)).sum()
            if contrib.requires_grad:
                contrib.backward()
    grads = {k: (v.grad.clone() if v.grad is not None else torch.zeros_like(v)) for k, v in params.items()}
    # a dropped sample's zero still back-propagates through its graph: a NaN there can reach the
    # parameters (0 · NaN); say which, instead of handing back a NaN silently
    bad = [k for k, g in grads.items() if not bool(torch.isfinite(g).all())]
    return GradResult(float(loss.detach()), primal, time.perf_counter() - t0, grads, res.invalid,
                      dict(res.discarded), bad)
