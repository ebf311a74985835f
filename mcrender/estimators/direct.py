"""Direct-lighting estimators over a batch of shading points (eq. 2, 5, 7, 15, 18).

`estimate_direct(scene, sp, sampler, cfg)` returns the reflected direct radiance
L_r(x, wo) = ∫ Le(r(x, wi), -wi) f(x, wi → wo) cos θi dwi, (N, 3), for any EstimatorConfig:
 - direction sampling only (uniform eq. 2, cosine, BSDF eq. 7): trace wi, collect emission;
 - light sampling only (area eq. 5 or solid angle): a shadow ray to a sampled light point;
 - multi-sample MIS (eq. 15) with n_dir and n_light samples and any heuristic (eq. 18);
 - one-sample MIS: pick one technique per point with probability c_k, weight f/(c_k p_k) · w_k.
The scene argument needs what `mcrender.integrators.contract.SceneLike` lists.

Gradient rule: directions, light points, technique choices and MIS weights are detached; f·cos,
Le and geometry terms are re-evaluated with autograd and divided by detached pdfs.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from ..bsdf.base import BSDFSample
from ..fused import fused
from ..geometry.interaction import spawn_ray, spawn_ray_to
from ..shading import ShadingPoint
from ..types import Interaction, Rays
from ..vecmath import nonfinite_rows, rows_where
from .config import EstimatorConfig, estimator_config
from .heuristics import mis_weight
from .techniques import eval_with_direction_pdf, fuses_bsdf_stages, sample_direction


def mean_over(x: Tensor, k: int) -> Tensor:
    """Mean of k consecutive rows (the k samples of each point), (N k, C) -> (N, C)."""
    return x if k == 1 else x.view(-1, k, x.shape[-1]).mean(1)


nonfinite = nonfinite_rows  # (N,) rows of x (N, C) holding a NaN or an infinity


def shadow_rays(sp: ShadingPoint, ls) -> Rays:
    """Shadow rays to light samples (finite points) or along wi (environment)."""
    si = sp.si
    finite = torch.isfinite(ls.dist)
    r = spawn_ray_to(si, torch.where(finite[:, None], ls.p, si.p + ls.wi), ls.n, ls.eps)
    if not torch.compiler.is_compiling() and bool(finite.all()):  # (fused: no host sync)
        return r
    r_inf = spawn_ray(si, ls.wi.detach())
    f = finite[:, None]
    return Rays(torch.where(f, r.o, r_inf.o), torch.where(f, r.d, r_inf.d),
                r.tmin, torch.where(finite, r.tmax, r_inf.tmax))


@fused
def _spawn_stage(si: Interaction, wi: Tensor) -> Rays:
    """`spawn_ray` for the direction samples as a fused stage (see mcrender.fused): where the
    directions' sampling runs eager (grouped by BSDF unit), the offset's eight passes (where,
    nextafter, sign, ...) are one loop."""
    return spawn_ray(si, wi)


def spawn_direction_rays(si: Interaction, wi: Tensor) -> Rays:
    """Rays leaving si along the sampled directions wi (N, 3): `spawn_ray`, fused."""
    return _spawn_stage(si, wi)


def closest_hits(scene, rays):
    """The closest hits for a fused stage to turn into interactions: `scene.intersect(rays,
    distances=False)` (Hits) where the scene splits trace into its two halves, else the
    Interaction of `scene.trace(rays)` (a SceneLike with trace alone)."""
    if hasattr(scene, "intersect") and hasattr(scene, "interaction"):
        return scene.intersect(rays, distances=False)
    return scene.trace(rays)


def closest_hits_and_occluded(scene, rays, shadow):
    """`closest_hits(scene, rays)` and `scene.occluded(shadow)`, traced in one pass where both
    are asked and the scene offers it (`intersect_and_occluded`: Embree's native loop), else one
    after the other; None for either (nothing to trace) gives None in its place."""
    if rays is not None and shadow is not None and hasattr(scene, "intersect_and_occluded") \
            and hasattr(scene, "interaction"):
        return scene.intersect_and_occluded(rays, shadow, distances=False)
    return (None if rays is None else closest_hits(scene, rays),
            None if shadow is None else scene.occluded(shadow))


def light_contribution(scene, sp: ShadingPoint, sampler, cfg: EstimatorConfig, *,
                       n_light: float = 1.0, n_dir: float = 0.0) -> Tensor:
    """One light sample per point: f cos Le V / p_light · w_light, (N, 3).

    n_light, n_dir: the counts (or one-sample probabilities) of the light and direction
    techniques in the MIS weight; n_dir = 0: no direction technique competes (weight 1).
    """
    c, rays = light_unshadowed(scene, sp, sampler, cfg, n_light=n_light, n_dir=n_dir)
    return shadowed(c, scene.occluded(rays))


def light_unshadowed(scene, sp: ShadingPoint, sampler, cfg: EstimatorConfig, *,
                     n_light: float = 1.0, n_dir: float = 0.0):
    """`light_contribution` before its shadow rays are traced: the unshadowed contribution
    (N, 3) and the shadow rays, for a caller that traces them together with other rays and
    then applies `shadowed`."""
    n = sp.rows
    u_choice, u_point = sampler.next_1d(n, "light_choice", sp.slot), sampler.next_2d(n, "light_point", sp.slot)
    return light_sample_setup(scene, sp, u_choice, u_point, cfg, n_light, n_dir)


def shadowed(c: Tensor, occluded: Tensor) -> Tensor:
    """c (N, 3) where its shadow ray is unoccluded, else 0; a non-finite value is never zeroed
    here: it reaches the integrator, which counts it."""
    return torch.where((~occluded | nonfinite(c))[:, None], c, 0.0)


# (fused where masking the materials is cheap, else grouped by material, eager: BSDFTable.fuses_well)
@fused(when=lambda scene, *a, **k: fuses_bsdf_stages(scene))
def light_sample_setup(scene, sp: ShadingPoint, u_choice: Tensor, u_point: Tensor, cfg: EstimatorConfig,
                       n_light: float = 1.0, n_dir: float = 0.0):
    """The unshadowed contribution f cos Le / p_light · w_light (N, 3) of one light sample per
    point (from the uniforms u_choice (N,), u_point (N, 2)) and its shadow rays; inactive
    samples (pdf 0 or f 0) get an empty interval (tmax = -1: no intersector work, not
    occluded) and contribution 0 (a fused stage, see mcrender.fused)."""
    ls = scene.lights.sample_li(sp.si, u_choice, u_point, mode=cfg.light)
    mis = cfg.uses_mis and n_dir > 0
    if mis:  # f at the (differentiable) light direction; the competing density is detached
        f, p_dir = eval_with_direction_pdf(scene, sp, ls.wi, cfg.direction)
    else:
        f = scene.bsdf_table.eval(sp, ls.wi)
    active = (ls.pdf > 0) & (f.detach().amax(-1) > 0)
    rays = shadow_rays(sp, ls)
    rays = Rays(rays.o, rays.d, rays.tmin, torch.where(active, rays.tmax, torch.full_like(rays.tmax, -1.0)))
    c = f * ls.weight
    if mis:
        w = mis_weight(pdf=ls.pdf, count=n_light, is_delta=ls.is_delta, other_pdfs=[p_dir],
                       other_counts=[n_dir], heuristic=cfg.heuristic, **cfg.mis_options)
        c = c * w[:, None]
    # (an inactive sample's NaN stays: the integrator counts it)
    return torch.where((active | nonfinite(c))[:, None], c, 0.0), rays


def emission_along(scene, sp: ShadingPoint, bs: BSDFSample, cfg: EstimatorConfig, *,
                   n_dir: float = 1.0, n_light: float = 0.0):
    """Trace the sampled directions bs.wi and collect weighted emission; (N, 3) and the hit.

    n_dir, n_light: the techniques' counts in the MIS weight; n_light = 0: no light technique
    competes (weight 1). With MIS, the light technique's density of the found emitter point
    enters the weight; delta lobes take weight 1.
    """
    rays = spawn_ray(sp.si, bs.wi)
    return _emission_stage(scene, sp.si, rays, closest_hits(scene, rays), bs, cfg, n_dir, n_light)


@fused
def _emission_stage(scene, x: Interaction, rays: Rays, hits, bs: BSDFSample, cfg: EstimatorConfig,
                    n_dir: float, n_light: float, with_hit: bool = True, light: Optional[tuple] = None):
    """The weighted emission found along the sampled directions rays.d from the points x, and
    the interactions found, None without with_hit (a fused stage; a caller that does not use
    them saves their ~60 bytes a row of results). hits: Hits, or the Interaction of a scene
    that only offers `trace`. light: (c (N, 3), occluded (N,)) of one light sample at each of
    the same points, whose shadowed contribution is added to the result (estimate_direct's one
    light and one direction sample a point, in this one pass instead of three eager ones)."""
    hit = hits if isinstance(hits, Interaction) else scene.interaction(rays, hits)
    L = torch.where(hit.valid[:, None], scene.lights.emitted(hit, -bs.wi), scene.lights.environment(bs.wi))
    c = L * bs.weight
    if n_light > 0 and not scene.lights.empty:
        p_light = scene.lights.pdf_li(x, bs.wi, hit, mode=cfg.light)
        w = mis_weight(pdf=bs.pdf, count=n_dir, is_delta=bs.is_delta, other_pdfs=[p_light],
                       other_counts=[n_light], heuristic=cfg.heuristic, **cfg.mis_options)
        c = c * w[:, None]
    c = torch.where(((bs.pdf > 0) | nonfinite(c) | torch.isnan(bs.pdf))[:, None], c, 0.0)
    if light is not None:
        c = c + shadowed(*light)
    return c, (hit if with_hit else None)


def estimate_direct(scene, sp: ShadingPoint, sampler, cfg=None) -> Tensor:
    """Reflected direct radiance at each shading point towards its wo, (N, 3), for an
    EstimatorConfig or a preset name.

    Example (research code, no integrator):
        >>> sp = ShadingPoint.make(si, -rays.d, scene.material(si))
        >>> L = estimate_direct(scene, sp, Sampler(0), "mis_balance")
    """
    cfg = estimator_config(cfg)
    n = sp.rows
    out = sp.wo.new_zeros(n, 3)
    if n == 0:
        return out
    nd, nl = cfg.dir_samples, cfg.light_samples
    if scene.lights.empty:
        nl = 0
    if cfg.one_sample and nd > 0 and nl > 0:
        return _one_sample(scene, sp, sampler, cfg)
    mis = cfg.uses_mis and nd > 0 and nl > 0
    # (random numbers: the light samples' first, then the directions'; the shadow rays and the
    # direction rays are traced in one pass)
    shadow = rays = None
    if nl > 0:
        c_light, shadow = light_unshadowed(scene, sp.repeat(nl), sampler, cfg, n_light=nl,
                                           n_dir=nd if mis else 0.0)
    if nd > 0:
        s2 = sp.repeat(nd)
        bs = sample_direction(scene, s2, cfg.direction, sampler)
        rays = spawn_direction_rays(s2.si, bs.wi)
    hits, occ = closest_hits_and_occluded(scene, rays, shadow)
    if nl == 1 and nd == 1 and mis and LIGHT_IN_EMISSION_STAGE:  # (one pass: see _emission_stage's light)
        return _emission_stage(scene, s2.si, rays, hits, bs, cfg, nd, nl, False, (c_light, occ))[0]
    if nl > 0:
        out = out + mean_over(shadowed(c_light, occ), nl)
    if nd > 0:
        c, _ = _emission_stage(scene, s2.si, rays, hits, bs, cfg, nd, nl if mis else 0.0, False)
        if nl > 0 and not mis:
            # light sampling already covers emitters with a density; direction samples only
            # add what it cannot find: emitters seen through delta lobes
            c = torch.where(bs.is_delta[:, None], c, 0.0)
        out = out + mean_over(c, nd)
    return out


# One light and one direction sample a point with MIS: the light sample's shadowed contribution
# is added inside the emission stage (one pass where the eager sum took three). The same values
# either way (to the sign of an exact zero): False (tests) takes the general sum.
LIGHT_IN_EMISSION_STAGE = True


def _one_sample(scene, sp: ShadingPoint, sampler, cfg: EstimatorConfig) -> Tensor:
    """One-sample MIS: technique k with probability c_k; estimate w_k f / (c_k p_k)."""
    n = sp.rows
    cl = cfg.light_prob
    pick_light = sampler.next_1d(n, "technique", sp.slot) < cl
    out = sp.wo.new_zeros(n, 3)
    li = rows_where(pick_light)
    di = rows_where(~pick_light)
    nl, nd = li.numel() > 0, di.numel() > 0
    # (as in estimate_direct: the light rows' numbers first, then the direction rows'; their
    # shadow and direction rays traced in one pass)
    shadow = rays = None
    if nl:
        c_light, shadow = light_unshadowed(scene, sp.index(li), sampler, cfg, n_light=cl, n_dir=1 - cl)
    if nd:
        s2 = sp.index(di)
        bs = sample_direction(scene, s2, cfg.direction, sampler)
        rays = spawn_direction_rays(s2.si, bs.wi)
    hits, occ = closest_hits_and_occluded(scene, rays, shadow)
    if nl:
        out = out.index_put((li,), shadowed(c_light, occ) / cl)
    if nd:
        c, _ = _emission_stage(scene, s2.si, rays, hits, bs, cfg, 1 - cl, cl, False)
        out = out.index_put((di,), c / (1 - cl))
    return out
