"""Direct-lighting estimators over a batch of shading points (eq. 2, 5, 7, 15, 18).

`estimate_direct(scene, si, wo, sampler, cfg)` returns the reflected direct radiance
L_r(x, wo) = ∫ Le(r(x, wi), -wi) f(x, wi → wo) cos θi dwi, (N, 3), for any EstimatorConfig:
 - direction sampling only (uniform eq. 2, cosine, BSDF eq. 7): trace wi, collect emission;
 - light sampling only (area eq. 5 or solid angle): a shadow ray to a sampled light point;
 - multi-sample MIS (eq. 15) with n_dir and n_light samples and any heuristic (eq. 18);
 - one-sample MIS: pick one technique per point with probability c_k, weight f/(c_k p_k) · w_k.
The scene argument only needs: bsdf_table, material(si), lights, trace(rays), occluded(rays).

Gradient rule: directions, light points, technique choices and MIS weights are detached; f·cos,
Le and geometry terms are re-evaluated with autograd and divided by detached pdfs.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..geometry.interaction import spawn_ray, spawn_ray_to
from ..types import Interaction, Rays
from .config import EstimatorConfig, estimator_config
from .heuristics import mis_weights
from .techniques import direction_pdf, sample_direction


def _repeat(si: Interaction, wo: Tensor, k: int):
    if k == 1:
        return si, wo
    idx = torch.arange(len(si), device=wo.device).repeat_interleave(k)
    return si.index(idx), wo[idx]


def _mean_over(x: Tensor, k: int) -> Tensor:
    return x if k == 1 else x.view(-1, k, x.shape[-1]).mean(1)


def shadow_rays(si: Interaction, ls) -> Rays:
    """Shadow rays to light samples (finite points) or along wi (environment)."""
    finite = torch.isfinite(ls.dist)
    r = spawn_ray_to(si, torch.where(finite[:, None], ls.p, si.p + ls.wi), ls.n)
    if bool(finite.all()):
        return r
    r_inf = spawn_ray(si, ls.wi.detach())
    f = finite[:, None]
    return Rays(torch.where(f, r.o, r_inf.o), torch.where(f, r.d, r_inf.d),
                r.tmin, torch.where(finite, r.tmax, r_inf.tmax))


def light_contribution(scene, si: Interaction, wo: Tensor, mat: Tensor, sampler, cfg: EstimatorConfig,
                       q_scale_light: float = 1.0, q_scale_dir: float = 0.0) -> Tensor:
    """One light sample per point: f cos Le V / p_light · w_light, (N, 3).

    q_scale_*: the counts n_k (or one-sample probabilities c_k) that scale densities in the MIS
    weight; q_scale_dir = 0 disables MIS (light sampling alone).
    """
    n = len(si)
    ls = scene.lights.sample_li(si, sampler.next_1d(n), sampler.next_2d(n), mode=cfg.light)
    f = scene.bsdf_table.eval(mat, si, wo, ls.wi)
    active = (ls.pdf > 0) & (f.detach().amax(-1) > 0)
    # one batch of shadow rays for all points; inactive ones get an empty interval (no work)
    rays = shadow_rays(si, ls)
    rays = Rays(rays.o, rays.d, rays.tmin, torch.where(active, rays.tmax, torch.full_like(rays.tmax, -1.0)))
    vis = active & ~scene.occluded(rays)
    w = torch.ones(n, dtype=wo.dtype, device=wo.device)
    if cfg.uses_mis and q_scale_dir > 0:
        p_dir = direction_pdf(scene, si, wo, ls.wi.detach(), mat, cfg.direction)
        q_light = torch.where(ls.is_delta, torch.full_like(ls.pdf, float("inf")), q_scale_light * ls.pdf)
        w = mis_weights(torch.stack([q_light, q_scale_dir * p_dir], -1), cfg.heuristic, cfg.beta,
                        cfg.cutoff_alpha)[:, 0]
    return torch.where(vis[:, None], f * ls.weight * w.detach()[:, None], 0.0)


def emission_along(scene, si: Interaction, wo: Tensor, mat: Tensor, bs, cfg: EstimatorConfig,
                   q_scale_dir: float = 1.0, q_scale_light: float = 0.0):
    """Trace the sampled directions bs.wi and collect weighted emission; (N, 3) and the hit.

    q_scale_light = 0: no light technique competes (weight 1). With MIS, the light technique's
    density pdf_li of the found emitter point enters the weight; delta lobes take weight 1.
    """
    rays = spawn_ray(si, bs.wi)
    hit = scene.trace(rays)
    L = torch.where(hit.valid[:, None], scene.lights.emitted(hit, -bs.wi), scene.lights.environment(bs.wi))
    w = torch.ones_like(bs.pdf)
    if q_scale_light > 0 and not scene.lights.empty:
        p_light = scene.lights.pdf_li(si, bs.wi, hit, mode=cfg.light)
        q_dir = torch.where(bs.is_delta, torch.full_like(bs.pdf, float("inf")), q_scale_dir * bs.pdf)
        w = mis_weights(torch.stack([q_dir, q_scale_light * p_light], -1), cfg.heuristic, cfg.beta,
                        cfg.cutoff_alpha)[:, 0]
    contrib = torch.where((bs.pdf > 0)[:, None], L * bs.weight * w.detach()[:, None], 0.0)
    return contrib, hit


def estimate_direct(scene, si: Interaction, wo: Tensor, sampler, cfg=None) -> Tensor:
    """Reflected direct radiance at si towards wo (N, 3) for an EstimatorConfig or preset name.

    Example (research code, no integrator):
        >>> L = estimate_direct(scene, si, -rays.d, Sampler(0), "mis_balance")
    """
    cfg = estimator_config(cfg)
    n = len(si)
    out = wo.new_zeros(n, 3)
    if n == 0:
        return out
    mat = scene.material(si)
    nd, nl = cfg.dir_samples, cfg.light_samples
    if scene.lights.empty:
        nl = 0
    if cfg.one_sample and nd > 0 and nl > 0:
        return _one_sample(scene, si, wo, mat, sampler, cfg)
    mis = cfg.uses_mis and nd > 0 and nl > 0
    if nl > 0:
        s2, w2 = _repeat(si, wo, nl)
        m2 = mat.repeat_interleave(nl) if nl > 1 else mat
        c = light_contribution(scene, s2, w2, m2, sampler, cfg, nl, nd if mis else 0.0)
        out = out + _mean_over(c, nl)
    if nd > 0:
        s2, w2 = _repeat(si, wo, nd)
        m2 = mat.repeat_interleave(nd) if nd > 1 else mat
        bs = sample_direction(scene, s2, w2, m2, cfg.direction, sampler)
        c, _ = emission_along(scene, s2, w2, m2, bs, cfg, nd, nl if mis else 0.0)
        if nl > 0 and not mis:
            # light sampling already covers emitters with a density; direction samples only
            # add what it cannot find: emitters seen through delta lobes
            c = torch.where(bs.is_delta[:, None], c, 0.0)
        out = out + _mean_over(c, nd)
    return out


def _one_sample(scene, si, wo, mat, sampler, cfg):
    """One-sample MIS: technique k with probability c_k; estimate w_k f / (c_k p_k)."""
    n = len(si)
    cl = cfg.light_prob
    pick_light = sampler.next_1d(n) < cl
    out = wo.new_zeros(n, 3)
    li = pick_light.nonzero()[:, 0]
    di = (~pick_light).nonzero()[:, 0]
    if li.numel():
        c = light_contribution(scene, si.index(li), wo[li], mat[li], sampler, cfg, cl, 1 - cl)
        out = out.index_put((li,), c / cl)
    if di.numel():
        s2 = si.index(di)
        bs = sample_direction(scene, s2, wo[di], mat[di], cfg.direction, sampler)
        c, _ = emission_along(scene, s2, wo[di], mat[di], bs, cfg, 1 - cl, cl)
        out = out.index_put((di,), c / (1 - cl))
    return out
