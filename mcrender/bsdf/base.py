"""The BSDF interface and its local-frame plumbing.

Every BSDF works in the shading frame (z = shading normal) and is batched over N points. Queries
take a `ShadingPoint` (interaction, wo, material, frame built once per vertex):

    eval(sp, wi)      f · |cos θi|, (N, 3)
    pdf(sp, wi)       solid-angle density of sample(), (N,); 0 for delta lobes
    eval_pdf(sp, wi)  both at once (overridden where sharing work pays: GGX, Phong)
    sample(sp, u1, u2) -> BSDFSample with weight f · |cos θi| / pdf
    albedo(sp)        directional albedo ρ(wo) (eq. 9-12), detached

Subclasses implement the *_local methods on local directions. Sampled directions are sampling
decisions (no gradient); weights are re-evaluated with autograd from the parameters, dividing by
a *detached* pdf, so that E[∂weight] = ∂E[weight] even when the pdf depends on the parameter.

A BSDF is a registered plugin (`mcrender.registry.BSDFS`): its `parameters` table gives names,
types, ranges and defaults; the ones marked differentiable are exposed by `params()`.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import ParameterError
from ..registry import Plugin
from ..shading import ShadingPoint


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

    @staticmethod
    def empty(like: Tensor) -> "BSDFSample":
        n = like.shape[0]
        return BSDFSample(like.new_zeros(n, 3), like.new_zeros(n, 3), like.new_zeros(n),
                          torch.zeros(n, dtype=torch.bool, device=like.device), like.new_ones(n))


def check_texture_range(tex, p, owner: str) -> None:
    """A texture's values must lie in the parameter's range, like a constant's (nothing is
    clamped): an error naming the material, the parameter and the texture."""
    lo, hi = tex.value_range()
    what = getattr(tex, "filename", None) or tex.name
    if (p.lo is not None and lo < p.lo) or (p.hi is not None and hi > p.hi):
        raise ParameterError(f"{owner}: texture {what} for '{p.name}' has values in [{lo:.6g}, {hi:.6g}], "
                             f"outside the parameter's range [{p.lo}, {p.hi}]")


class BSDF(Plugin):
    """Base class. Subclasses set `name`, `parameters` and implement the *_local methods."""

    # lazily built tables, derived from the (hashed) parameters: not part of a compiled stage's
    # package key (mcrender.aot), so a scene hashes the same before and after they exist
    _fingerprint_skip = ("_table", "_tables", "_alb")

    has_delta = False   # some lobe is a Dirac delta
    has_smooth = True   # some lobe has a density (can be hit by light sampling)
    name = "bsdf"
    # example parameter sets the registry's contract tests use (defaults when empty)
    examples: tuple = ()

    textures: dict = {}  # parameter name -> Texture (per-point values, see `at`)
    # whether albedo() of a merged copy (see merge_key) is right: False where the albedo comes from
    # a table built from one material's own parameters
    albedo_merges = True

    def _init_params(self, values: dict, device="cpu") -> None:
        """Set the differentiable parameters named in `values` as range-checked tensors; a
        texture (for a parameter marked texture=True) is kept in `textures`, and the attribute
        holds its mean as a constant stand-in until the BSDF is bound to points (`at`)."""
        from ..textures import is_texture_spec, make_texture
        for p in self.parameters:
            if p.differentiable and p.name in values:
                v = values[p.name]
                if p.texture and is_texture_spec(v):
                    tex = make_texture(v, key=f"{self.name}.{p.name}").to(device)
                    check_texture_range(tex, p, self.name)
                    self.textures = {**self.textures, p.name: tex}
                    setattr(self, p.name, tex.mean_as(p.type).to(device))
                elif is_texture_spec(v):
                    raise ParameterError(f"{self.name}: '{p.name}' cannot be a texture")
                else:
                    setattr(self, p.name, p.tensor(v, self.name, device))

    def at(self, sp: ShadingPoint) -> "BSDF":
        """This BSDF with its textured parameters evaluated at the points of sp: (N, 3) or (N,)
        tensors (itself when nothing is textured)."""
        if not self.textures:
            return self
        self._prepare_constants()
        b = copy.copy(self)
        for k, tex in self.textures.items():
            setattr(b, k, tex.eval_as(sp.si.uv, self.param(k).type))
        return b

    def merge_key(self):
        """Materials of one kind that differ only in their tensor parameters evaluate as one,
        with those parameters gathered per point (`merge`, used by BSDFTable): one evaluation
        instead of one per material. The key names the kind and every other setting (equal keys:
        mergeable); None (the default, and any textured material): never merged."""
        return None

    @staticmethod
    def merge(members: list, which: Tensor) -> "BSDF":
        """One BSDF standing for `members` (of equal merge_key) at N points: a copy of the first
        whose differentiable parameters are per point, (N, ...) rows of the members' values
        stacked (gradients reach each member's own tensors); which: (N,) long, each point's
        member."""
        b = copy.copy(members[0])
        for name in members[0].params():
            setattr(b, name, torch.stack([getattr(m, name) for m in members])[which])
        return b

    def _prepare_constants(self) -> None:
        """Build what a bound copy shares with this BSDF (tables from the mean parameters)."""

    @property
    def sampling_iterates(self) -> bool:
        """Whether sample() runs an iterative inversion (overridden: Beckmann visible normals)."""
        return False

    @property
    def sample_fuses(self) -> bool:
        """Whether sample() is worth running fused, on every lane of a masked query: False where
        it or a nested material's iterates (Beckmann visible normals, 2^18 rows on the 2-core
        CPU: 548 ns per row compiled, 367 eager, before any lane of another material)."""
        kids = [getattr(self, "inner", None)] + list(getattr(self, "parts", ()))
        return not self.sampling_iterates and all(k.sample_fuses for k in kids if k is not None)

    @property
    def needs_tangents(self) -> bool:
        """Whether the shading frame's tangent must follow ∂p/∂u (anisotropy, normal maps),
        here or in a nested material."""
        kids = [getattr(self, "inner", None)] + list(getattr(self, "parts", ()))
        return bool(getattr(self, "anisotropic", False)) or any(k.needs_tangents for k in kids if k is not None)

    # -- parameters ------------------------------------------------------------------
    @property
    def param_names(self) -> tuple:
        out = []
        for p in self.parameters:
            if p.differentiable:
                tex = self.textures.get(p.name)
                if tex is None and getattr(self, p.name, None) is None:
                    continue  # an optional parameter this material does not use (alpha_u of an isotropic one)
                out += [p.name] if tex is None else [f"{p.name}.{k}" for k in tex.params()]
        return tuple(out)

    def params(self) -> dict:
        """Differentiable parameters by name (tensors that may require grad); a texture's
        tensors as '<parameter>.<name>' (e.g. 'reflectance.data')."""
        out = {}
        for p in self.parameters:
            if p.differentiable:
                tex = self.textures.get(p.name)
                if tex is None and getattr(self, p.name, None) is None:
                    continue
                if tex is None:
                    out[p.name] = getattr(self, p.name)
                else:
                    out.update({f"{p.name}.{k}": v for k, v in tex.params().items()})
        return out

    def set_param(self, key: str, value: Tensor) -> None:
        if key not in self.param_names:
            raise ParameterError(f"material '{self.name}' has no parameter {key!r}; it has {self.param_names}")
        if "." in key and key.split(".", 1)[0] in self.textures:
            name, sub = key.split(".", 1)
            self.textures[name].set_param(sub, value)
        else:
            setattr(self, key, self.param(key).tensor(value, self.name))
        self._invalidate()

    def _invalidate(self):
        pass

    # -- world-space interface (ShadingPoint) -----------------------------------------------
    def eval(self, sp: ShadingPoint, wi: Tensor) -> Tensor:
        """f(wo, wi) · |cos θi|, (N, 3)."""
        return self.at(sp).eval_local(sp.wo_local, sp.to_local(wi))

    def pdf(self, sp: ShadingPoint, wi: Tensor) -> Tensor:
        """Solid-angle density of sample() producing wi, (N,); 0 for delta lobes."""
        return self.at(sp).pdf_local(sp.wo_local, sp.to_local(wi))

    def eval_pdf(self, sp: ShadingPoint, wi: Tensor):
        """(eval, pdf) at wi: one change of frame."""
        return self.at(sp).eval_pdf_local(sp.wo_local, sp.to_local(wi))

    def sample(self, sp: ShadingPoint, u1: Tensor, u2: Tensor) -> BSDFSample:
        """u1: (N,) lobe choice, u2: (N, 2) direction.

        The sampled world direction is detached (a sampling decision). For smooth lobes, when
        gradients are wanted, the weight is re-evaluated as eval(wo, wi) / stopgrad(pdf) with the
        differentiable shading frame, so changes of the normal and parameters reach the weight.
        """
        b = self.at(sp)
        s = b.sample_local(sp.wo_local.detach(), u1, u2)
        wi = sp.frame_detached.to_world(s.wi).detach()
        weight = s.weight
        grad = torch.is_grad_enabled() and self._needs_grad(sp)
        if self.has_smooth and grad:
            smooth = ~s.is_delta & (s.pdf > 0)
            w = b.eval_local(sp.wo_local, sp.to_local(wi)) / torch.where(smooth, s.pdf, torch.ones_like(s.pdf))[:, None]
            weight = torch.where(smooth[:, None], w, weight)
        if self.has_delta and grad:
            # a delta lobe's direction and weight are functions of wo, the normal and the IOR, not
            # sampling decisions: re-derive both with autograd from the attached wo (the same
            # random numbers choose the same lobes: choices depend on values only)
            wl = b.delta_direction_local(sp.wo_local, s)
            if wl is not None:
                wi = torch.where(s.is_delta[:, None], sp.frame.to_world(wl), wi)
                weight = torch.where(s.is_delta[:, None], b.sample_local(sp.wo_local, u1, u2).weight, weight)
        return BSDFSample(wi, weight, s.pdf, s.is_delta, s.eta)

    def delta_direction_local(self, wo: Tensor, s: BSDFSample):
        """The directions of the delta lobes chosen in `s`, differentiable in wo and the
        parameters, (N, 3) local; None if the BSDF has no delta lobe."""
        return None

    def _needs_grad(self, sp: ShadingPoint) -> bool:
        return sp.ns.requires_grad or sp.wo.requires_grad or any(
            torch.is_tensor(p) and p.requires_grad for p in self.params().values())

    def albedo(self, sp: ShadingPoint) -> Tensor:
        """Directional albedo ρ(wo) = ∫ f cos dwi (eq. 9-12), (N, 3), detached."""
        return self.at(sp).albedo_local(sp.wo_local)

    # -- local-frame implementation -------------------------------------------------------------
    def eval_local(self, wo, wi):
        raise NotImplementedError

    def pdf_local(self, wo, wi):
        raise NotImplementedError

    def eval_pdf_local(self, wo, wi):
        return self.eval_local(wo, wi), self.pdf_local(wo, wi)

    def sample_local(self, wo, u1, u2) -> BSDFSample:
        raise NotImplementedError

    def albedo_local(self, wo):
        raise NotImplementedError

    def to(self, device):
        for p in self.parameters:
            if p.differentiable and isinstance(getattr(self, p.name, None), Tensor):
                setattr(self, p.name, getattr(self, p.name).to(device))
        for t in self.textures.values():
            t.to(device)
        self._invalidate()
        return self


class DeltaBSDF(BSDF):
    """A BSDF whose every lobe is a Dirac delta: eval and pdf are 0 for any given direction."""

    has_delta = True
    has_smooth = False

    def eval_local(self, wo, wi):
        return wo.new_zeros(wo.shape[0], 3)

    def pdf_local(self, wo, wi):
        return wo.new_zeros(wo.shape[0])


def reflect_local(w: Tensor) -> Tensor:
    """Mirror direction about the local normal."""
    return torch.stack([-w[:, 0], -w[:, 1], w[:, 2]], -1)


def smooth_sample_result(bsdf: BSDF, wo: Tensor, wi: Tensor, valid: Tensor) -> BSDFSample:
    """Weight = eval / detached pdf for a smooth lobe; invalid samples get pdf = weight = 0."""
    f, pdf = bsdf.eval_pdf_local(wo, wi)
    pdf = pdf.detach()
    valid = valid & ~(pdf <= 0)  # a NaN pdf gives a NaN weight, which the integrator counts
    pdf = torch.where(valid, pdf, torch.zeros_like(pdf))
    weight = torch.where(valid[:, None], f / torch.where(valid, pdf, torch.ones_like(pdf))[:, None],
                         torch.zeros_like(f))
    n = wo.shape[0]
    return BSDFSample(wi.detach(), weight, pdf, torch.zeros(n, dtype=torch.bool, device=wo.device),
                      torch.ones(n, dtype=wo.dtype, device=wo.device))
