"""The BSDF interface and its local-frame plumbing.

Every BSDF works in the shading frame (z = shading normal) and is batched over N points.
`eval` returns f · |cos θi|, `pdf` the solid-angle density of `sample`, and `sample` returns the
weight f · |cos θi| / pdf. Sampled directions are sampling decisions (no gradient); weights are
re-evaluated with autograd from the parameters, dividing by a *detached* pdf, so that
E[∂weight] = ∂E[weight] even when the pdf depends on the parameter.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import ParameterError
from ..sampling.frame import Frame
from ..types import Interaction


@dataclass(frozen=True)
class BSDFSample:
    """wi: (N, 3) world direction; weight: (N, 3) f·|cos|/pdf (0 where invalid);
    pdf: (N,) solid-angle density (1 for delta lobes); is_delta: (N,) bool;
    eta: (N,) relative IOR crossed (1 for reflection), for the η² Russian-roulette rule."""

    wi: Tensor
    weight: Tensor
    pdf: Tensor
    is_delta: Tensor
    eta: Tensor

    @property
    def valid(self) -> Tensor:
        return self.pdf > 0


def as_param(value, name: str, shape=3, lo=None, hi=None, device="cpu", dtype=torch.float32,
             owner: str = "bsdf") -> Tensor:
    """Convert a float / list / tensor parameter and validate its range."""
    t = value if torch.is_tensor(value) else torch.as_tensor(value, dtype=dtype, device=device)
    if shape == 3 and t.numel() == 1:
        t = t.reshape(1).expand(3).clone()
    if shape == 3 and t.shape != (3,):
        raise ParameterError(f"{owner}: '{name}' must be a scalar or an RGB triple, got shape {tuple(t.shape)}")
    if shape == 1:
        if t.numel() != 1:
            raise ParameterError(f"{owner}: '{name}' must be a scalar, got shape {tuple(t.shape)}")
        t = t.reshape(())
    v = t.detach()
    if not bool(torch.isfinite(v).all()):
        raise ParameterError(f"{owner}: '{name}' must be finite, got {v.tolist()}")
    if lo is not None and bool((v < lo).any()):
        raise ParameterError(f"{owner}: '{name}' must be >= {lo}, got {v.tolist()}")
    if hi is not None and bool((v > hi).any()):
        raise ParameterError(f"{owner}: '{name}' must be <= {hi}, got {v.tolist()}")
    return t


class BSDF:
    """Base class. Subclasses implement the *_local methods on local directions (N, 3)."""

    has_delta = False   # some lobe is a Dirac delta
    has_smooth = True   # some lobe has a density (can be hit by light sampling)
    param_names: tuple = ()
    name = "bsdf"

    # -- parameters ------------------------------------------------------------------
    @property
    def params(self) -> dict:
        return {k: getattr(self, k) for k in self.param_names}

    def set_param(self, key: str, value: Tensor) -> None:
        if key not in self.param_names:
            raise KeyError(f"{self.name} has no parameter {key!r}; it has {self.param_names}")
        setattr(self, key, value)
        self._invalidate()

    def _invalidate(self):
        pass

    # -- world-space interface --------------------------------------------------------------
    def eval(self, si: Interaction, wo: Tensor, wi: Tensor) -> Tensor:
        """f(wo, wi) · |cos θi|, (N, 3)."""
        fr = Frame.from_normal(si.ns)
        return self.eval_local(fr.to_local(wo), fr.to_local(wi))

    def pdf(self, si: Interaction, wo: Tensor, wi: Tensor) -> Tensor:
        """Solid-angle density of sample() producing wi, (N,); 0 for delta lobes."""
        fr = Frame.from_normal(si.ns)
        return self.pdf_local(fr.to_local(wo), fr.to_local(wi))

    def sample(self, si: Interaction, wo: Tensor, u1: Tensor, u2: Tensor) -> BSDFSample:
        """u1: (N,) lobe choice, u2: (N, 2) direction.

        The sampled world direction is detached (a sampling decision). For smooth lobes, when
        gradients are wanted, the weight is re-evaluated as eval(wo, wi) / stopgrad(pdf) with the
        differentiable shading frame, so changes of the normal and parameters reach the weight.
        """
        fr = Frame.from_normal(si.ns.detach())
        s = self.sample_local(fr.to_local(wo.detach()), u1, u2)
        wi = fr.to_world(s.wi).detach()
        weight = s.weight
        if self.has_smooth and torch.is_grad_enabled() and self._needs_grad(si, wo):
            smooth = ~s.is_delta & (s.pdf > 0)
            w = self.eval(si, wo, wi) / torch.where(smooth, s.pdf, torch.ones_like(s.pdf))[:, None]
            weight = torch.where(smooth[:, None], w, weight)
        return BSDFSample(wi, weight, s.pdf, s.is_delta, s.eta)

    def _needs_grad(self, si: Interaction, wo: Tensor) -> bool:
        return si.ns.requires_grad or wo.requires_grad or any(
            torch.is_tensor(p) and p.requires_grad for p in self.params.values())

    def albedo(self, si: Interaction, wo: Tensor) -> Tensor:
        """Directional albedo ρ(wo) = ∫ f cos dwi (eq. 9-12), (N, 3), detached."""
        fr = Frame.from_normal(si.ns)
        return self.albedo_local(fr.to_local(wo))

    # -- local-frame implementation -------------------------------------------------------------
    def eval_local(self, wo, wi):
        raise NotImplementedError

    def pdf_local(self, wo, wi):
        raise NotImplementedError

    def sample_local(self, wo, u1, u2) -> BSDFSample:
        raise NotImplementedError

    def albedo_local(self, wo):
        raise NotImplementedError

    def to(self, device):
        for k in self.param_names:
            setattr(self, k, getattr(self, k).to(device))
        self._invalidate()
        return self


def reflect_local(w: Tensor) -> Tensor:
    """Mirror direction about the local normal."""
    return torch.stack([-w[:, 0], -w[:, 1], w[:, 2]], -1)


def smooth_sample_result(bsdf: BSDF, wo: Tensor, wi: Tensor, valid: Tensor) -> BSDFSample:
    """Weight = eval / detached pdf for a smooth lobe; invalid samples get pdf = weight = 0."""
    pdf = bsdf.pdf_local(wo, wi).detach()
    valid = valid & (pdf > 0)
    pdf = torch.where(valid, pdf, torch.zeros_like(pdf))
    f = bsdf.eval_local(wo, wi)
    weight = torch.where(valid[:, None], f / torch.where(valid, pdf, torch.ones_like(pdf))[:, None],
                         torch.zeros_like(f))
    n = wo.shape[0]
    return BSDFSample(wi.detach(), weight, pdf, torch.zeros(n, dtype=torch.bool, device=wo.device),
                      torch.ones(n, dtype=wo.dtype, device=wo.device))
