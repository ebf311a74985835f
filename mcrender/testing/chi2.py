"""Pearson χ² goodness-of-fit of a direction sampler against its pdf.

Directions are binned on a (θ, φ) grid around an axis (optionally a cap θ <= θmax, to resolve
sharp lobes); the expected count of each cell is N times the pdf integrated over the cell with
Gauss–Legendre quadrature. Samples that failed or fell outside the cap go to one extra cell whose
expectation is N (1 - ∫ pdf). Cells expecting fewer than 5 samples are pooled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import torch
from torch import Tensor


def sidak_alpha(alpha: float, n_tests: int) -> float:
    """Per-test significance so that n_tests independent tests keep family-wise level alpha."""
    return 1.0 - (1.0 - alpha) ** (1.0 / max(n_tests, 1))


@dataclass
class ChiSquareResult:
    statistic: float
    dof: int
    p_value: float
    significance: float
    integral: float  # ∫ pdf over the sphere (over the cap if theta_max < π)
    valid_fraction: float
    message: str = ""

    @property
    def passed(self) -> bool:
        return self.p_value > self.significance and not self.message

    def __str__(self):
        return (f"χ²={self.statistic:.1f} dof={self.dof} p={self.p_value:.3g} "
                f"(α={self.significance:.2g}) ∫pdf={self.integral:.5f} "
                f"valid={self.valid_fraction:.5f} {self.message}")


def _rotation_to(axis: Optional[Tensor]):
    if axis is None:
        return None
    from ..sampling.frame import Frame
    a = torch.as_tensor(axis, dtype=torch.float64).reshape(1, 3)
    a = a / a.norm()
    return Frame.from_normal(a)


def chi2_sphere_test(sample: Callable[[int], tuple], pdf: Callable[[Tensor], Tensor],
                     n: int = 1_000_000, res_theta: int = 48, res_phi: int = 96,
                     axis=None, theta_max: float = math.pi, alpha: float = 0.01,
                     n_tests: int = 1, quad: int = 8, min_expected: float = 5.0,
                     refine: int = 40) -> ChiSquareResult:
    """χ² test of `sample(n) -> (w (n, 3), valid (n,) bool)` against `pdf(w (m, 3)) -> (m,)`.

    axis: the pole of the (θ, φ) grid (default +z); theta_max: cap half-angle of the grid.
    Cells where the pdf is zero at some quadrature nodes and not at others, or varies by more
    than 25%, may straddle a discontinuity (a light's edge, the horizon off the grid): those are
    re-integrated with a `refine`² midpoint rule, since Gauss–Legendre assumes a smooth integrand.
    Example:
        >>> from mcrender.sampling import sample_cosine_hemisphere, pdf_cosine_hemisphere
        >>> r = chi2_sphere_test(lambda n: (sample_cosine_hemisphere(torch.rand(n, 2)), None),
        ...                      pdf_cosine_hemisphere, n=100_000)
        >>> r.passed
        True
    """
    frame = _rotation_to(axis)
    sig = sidak_alpha(alpha, n_tests)
    w, valid = sample(n)
    w = w.detach()
    if valid is None:
        valid = torch.ones(w.shape[0], dtype=torch.bool, device=w.device)
    w, valid = w.double().cpu(), valid.cpu()
    finite = torch.isfinite(w).all(-1)
    if bool((valid & ~finite).any()):
        return ChiSquareResult(float("nan"), 0, 0.0, sig, float("nan"), 0.0, "NaN/Inf samples")
    w = torch.where(finite[:, None], w, torch.zeros_like(w))
    norm = w.norm(dim=-1)
    if bool((valid & ((norm - 1).abs() > 1e-3)).any()):
        return ChiSquareResult(float("nan"), 0, 0.0, sig, float("nan"), 0.0, "non-unit samples")
    if frame is not None:
        w = torch.stack([(w * frame.s).sum(-1), (w * frame.t).sum(-1), (w * frame.n).sum(-1)], -1)
    theta = torch.acos(w[:, 2].clamp(-1, 1))
    phi = torch.atan2(w[:, 1], w[:, 0]) % (2 * math.pi)
    it = (theta / theta_max * res_theta).floor().long()
    ip = (phi / (2 * math.pi) * res_phi).floor().long().clamp(0, res_phi - 1)
    inside = valid & (it < res_theta)
    cell = torch.where(inside, it.clamp_max(res_theta - 1) * res_phi + ip,
                       torch.full_like(it, res_theta * res_phi))
    observed = torch.bincount(cell, minlength=res_theta * res_phi + 1).double().numpy()

    # expected: Gauss–Legendre in each cell of ∫∫ pdf sinθ dθ dφ
    x, wq = np.polynomial.legendre.leggauss(quad)
    dth, dph = theta_max / res_theta, 2 * math.pi / res_phi
    th = (np.arange(res_theta)[:, None] + (x[None, :] + 1) / 2) * dth  # (Rt, q)
    ph = (np.arange(res_phi)[:, None] + (x[None, :] + 1) / 2) * dph  # (Rp, q)
    TH = th[:, None, :, None]
    PH = ph[None, :, None, :]
    st, ct = np.sin(TH), np.cos(TH)
    dirs = np.stack(np.broadcast_arrays(st * np.cos(PH), st * np.sin(PH), ct), -1).reshape(-1, 3)
    dev = getattr(sample, "device", "cpu")

    def eval_pdf(d):
        if frame is not None:
            d = d[:, 0:1] * frame.s + d[:, 1:2] * frame.t + d[:, 2:3] * frame.n
        out = [pdf(c.to(torch.float32).to(dev)).detach().double().cpu() for c in torch.split(d, 1 << 18)]
        return torch.cat(out).numpy()

    pv = eval_pdf(torch.as_tensor(dirs)).reshape(res_theta, res_phi, quad, quad)
    if not np.isfinite(pv).all():
        return ChiSquareResult(float("nan"), 0, 0.0, sig, float("nan"), 0.0, "NaN/Inf pdf")
    wts = (wq[:, None] * wq[None, :]) * (dth / 2) * (dph / 2)
    integ = (pv * np.sin(th)[:, None, :, None] * wts[None, None]).sum((-1, -2))
    nodes = pv.reshape(res_theta, res_phi, -1)
    zero = nodes == 0
    lo, hi = nodes.min(-1), nodes.max(-1)
    # a zero/non-zero mix, or a jump (e.g. between two triangles of different solid angle)
    flag = (zero.any(-1) & ~zero.all(-1)) | (hi > 1.25 * lo) & (lo > 0)
    # a thin feature can slip between the nodes of a cell next to a flagged one: dilate by one
    # cell in θ and (cyclically) in φ
    grown = flag.copy()
    grown[1:] |= flag[:-1]
    grown[:-1] |= flag[1:]
    grown |= np.roll(grown, 1, axis=1) | np.roll(grown, -1, axis=1)
    mixed = np.argwhere(grown)
    if refine and len(mixed):
        g = (np.arange(refine) + 0.5) / refine
        for part in np.array_split(mixed, max(1, len(mixed) * refine * refine // (1 << 20) + 1)):
            t_ = (part[:, 0:1] + g[None]) * dth  # (m, r)
            p_ = (part[:, 1:2] + g[None]) * dph
            T, P = t_[:, :, None], p_[:, None, :]
            st, ct = np.sin(T), np.cos(T)
            d = np.stack(np.broadcast_arrays(st * np.cos(P), st * np.sin(P), ct), -1).reshape(-1, 3)
            v = eval_pdf(torch.as_tensor(d)).reshape(len(part), refine, refine)
            if not np.isfinite(v).all():
                return ChiSquareResult(float("nan"), 0, 0.0, sig, float("nan"), 0.0, "NaN/Inf pdf")
            integ[part[:, 0], part[:, 1]] = (v * np.broadcast_to(st, v.shape)).sum((1, 2)) * dth * dph / refine ** 2
    total = float(integ.sum())
    expected = np.concatenate([integ.reshape(-1) * n, [max(n * (1 - total), 0.0)]])
    vf = float(valid.double().mean())

    order = np.argsort(expected)
    exp_s, obs_s = expected[order], observed[order]
    small = exp_s < min_expected
    pooled_e, pooled_o = exp_s[small].sum(), obs_s[small].sum()
    e = list(exp_s[~small])
    o = list(obs_s[~small])
    msg = ""
    if pooled_e > 0 or pooled_o > 0:
        if pooled_e < min_expected and e:
            e[0] += pooled_e
            o[0] += pooled_o
        else:
            e.append(pooled_e)
            o.append(pooled_o)
    e, o = np.asarray(e), np.asarray(o)
    if np.any((e == 0) & (o > 0)):
        msg = "samples where the pdf is zero"
    e = np.maximum(e, 1e-300)
    stat = float(((o - e) ** 2 / e).sum())
    dof = len(e) - 1
    from scipy.stats import chi2 as _chi2
    p = float(_chi2.sf(stat, dof)) if dof > 0 else 1.0
    return ChiSquareResult(stat, dof, p, sig, total, vf, msg)
