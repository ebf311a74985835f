"""Image error metrics against a reference, for HDR renders.

Definitions (x: test image, r: reference, means over pixels and channels):
    MSE    = mean((x - r)²)                 RMSE = sqrt(MSE)
    relMSE = mean((x - r)² / (r² + ε)),      ε = 1e-2   (relative error, robust near black)
    MAPE   = mean(|x - r| / (|r| + ε)),      ε = 1e-2
    PSNR   = 10 log10(range² / MSE(T(x), T(r)))
    SSIM   = mean SSIM(T(x), T(r)) with an 11x11 Gaussian window (σ = 1.5) over the valid
             region (no padding), constants K1 = 0.01, K2 = 0.03, as in Wang et al. 2004
    *_robust: the same without the 0.1% of pixels with the largest error (SeeSharp's
             outlier-robust variant: a handful of fireflies does not decide a comparison)
    FLIP   = mean HDR-FLIP error (NVIDIA's perceptual metric, package `flip-evaluator`) of the
             linear images, negative values clipped to 0 (FLIP's HDR mode needs them >= 0)
T is the tone mapping named by `tonemap`: 'srgb' (clip to [0, 1] then the sRGB curve; range 1,
the default), 'clip' (clip to [0, 1]; range 1) or None (raw values; pass `data_range`).
PSNR and SSIM use kornia (torch, differentiable); tests cross-check them with scikit-image.
An input with NaN or Inf raises an error that says how many: it is never averaged away.
efficiency = 1 / (MSE · seconds).
"""
from __future__ import annotations

import torch
from torch import Tensor

from .errors import InputError
from .io.png import srgb_encode

EPS = 1e-2
METRICS = ("mse", "rmse", "relmse", "mape", "psnr", "ssim", "mse_robust", "relmse_robust", "flip")
ROBUST_DROP = 1e-3  # fraction of pixels the robust variants leave out


def _check(x: Tensor, ref: Tensor):
    x = torch.as_tensor(x)
    ref = torch.as_tensor(ref)
    if x.shape != ref.shape:
        raise InputError(f"image shapes differ: {tuple(x.shape)} vs reference {tuple(ref.shape)}")
    for name, t in (("image", x), ("reference", ref)):
        bad = ~torch.isfinite(t)
        if bool(bad.any()):
            raise InputError(f"{name} contains {int(bad.sum())} NaN/Inf values")
    return x.double() if not x.requires_grad else x, ref.double() if not ref.requires_grad else ref


def mse(x, ref) -> Tensor:
    x, ref = _check(x, ref)
    return ((x - ref) ** 2).mean()


def rmse(x, ref) -> Tensor:
    return mse(x, ref).sqrt()


def relmse(x, ref, eps: float = EPS) -> Tensor:
    x, ref = _check(x, ref)
    return ((x - ref) ** 2 / (ref ** 2 + eps)).mean()


def _drop_top(per_pixel: Tensor, fraction: float = ROBUST_DROP) -> Tensor:
    """Mean of a per-pixel error map (H, W) without its largest `fraction` of pixels."""
    v = per_pixel.reshape(-1)
    k = int(v.numel() * fraction)
    if k == 0:
        return v.mean()
    return torch.topk(v, v.numel() - k, largest=False).values.mean()


def mse_robust(x, ref, fraction: float = ROBUST_DROP) -> Tensor:
    """MSE without the `fraction` of pixels whose (channel-mean) squared error is largest."""
    x, ref = _check(x, ref)
    return _drop_top(((x - ref) ** 2).mean(-1), fraction)


def relmse_robust(x, ref, eps: float = EPS, fraction: float = ROBUST_DROP) -> Tensor:
    x, ref = _check(x, ref)
    return _drop_top(((x - ref) ** 2 / (ref ** 2 + eps)).mean(-1), fraction)


def flip(x, ref) -> Tensor:
    """Mean HDR-FLIP error of linear RGB images (H, W, 3); needs the `flip-evaluator` package."""
    x, ref = _check(x, ref)
    try:
        import flip_evaluator
    except ImportError:
        raise InputError("the flip metric needs NVIDIA's FLIP package: pip install flip-evaluator") from None
    import numpy as np
    a = np.ascontiguousarray(ref.detach().clamp_min(0).float().cpu().numpy())
    b = np.ascontiguousarray(x.detach().clamp_min(0).float().cpu().numpy())
    return torch.tensor(float(flip_evaluator.evaluate(a, b, "HDR", applyMagma=False)[1]), dtype=torch.float64)


def mape(x, ref, eps: float = EPS) -> Tensor:
    x, ref = _check(x, ref)
    return ((x - ref).abs() / (ref.abs() + eps)).mean()


def _tonemap(x: Tensor, tonemap):
    if tonemap is None:
        return x
    if tonemap == "clip":
        return x.clamp(0, 1)
    if tonemap == "srgb":
        return srgb_encode(x)
    raise InputError(f"unknown tonemap {tonemap!r}; use 'srgb', 'clip' or None")


def _range(tonemap, data_range):
    if data_range is not None:
        return float(data_range)
    if tonemap is None:
        raise InputError("tonemap=None needs an explicit data_range")
    return 1.0


def psnr(x, ref, tonemap="srgb", data_range=None) -> Tensor:
    x, ref = _check(x, ref)
    rng = _range(tonemap, data_range)
    import kornia
    a, b = _tonemap(x, tonemap), _tonemap(ref, tonemap)
    m = ((a - b) ** 2).mean()
    if float(m) == 0:
        return torch.tensor(float("inf"), dtype=a.dtype)
    return kornia.metrics.psnr(a, b, rng)


def ssim(x, ref, tonemap="srgb", data_range=None, window: int = 11) -> Tensor:
    """Mean SSIM over the valid region, (H, W, 3) or (H, W) inputs."""
    x, ref = _check(x, ref)
    rng = _range(tonemap, data_range)
    import kornia
    a, b = _tonemap(x, tonemap), _tonemap(ref, tonemap)
    if a.ndim == 2:
        a, b = a[..., None], b[..., None]
    a = a.permute(2, 0, 1)[None].float()
    b = b.permute(2, 0, 1)[None].float()
    if min(a.shape[-2:]) < window:
        raise InputError(f"SSIM needs images of at least {window}x{window} pixels")
    m = kornia.metrics.ssim(a, b, window, max_val=rng, padding="valid")
    return m.mean().double()


def efficiency(mse_value: float, seconds: float) -> float:
    """1 / (MSE · time): higher is better; comparable across estimators at any budget."""
    return 1.0 / max(mse_value * seconds, 1e-300)


def compute(x, ref, names=METRICS, tonemap="srgb", data_range=None) -> dict:
    """{name: value} of the named metrics; psnr and ssim use `tonemap` and `data_range`."""
    table = {"mse": mse, "rmse": rmse, "relmse": relmse, "mape": mape, "mse_robust": mse_robust,
             "relmse_robust": relmse_robust, "flip": flip,
             "psnr": lambda a, b: psnr(a, b, tonemap, data_range), "ssim": lambda a, b: ssim(a, b, tonemap, data_range)}
    unknown = [n for n in names if n not in table]
    if unknown:
        raise InputError(f"unknown metric(s) {unknown}; choose from {METRICS}")
    return {n: float(table[n](x, ref)) for n in names}


# -- statistics a paper can quote ----------------------------------------------------------------
def reference_noise(ref, ref_var, eps: float = EPS) -> dict:
    """What a noisy reference adds to the expected MSE and relMSE of any test image: for a test
    image x independent of the reference r (per-pixel variance of its mean `ref_var`),
    E[(x - r)²] = E[(x - μ)²] + Var[r], so mean(ref_var) is subtracted from MSE; for relMSE the
    first-order term mean(ref_var / (r² + ε)). The robust variants get the same terms."""
    ref, ref_var = torch.as_tensor(ref).double(), torch.as_tensor(ref_var).double()
    return {"mse": float(ref_var.mean()), "relmse": float((ref_var / (ref ** 2 + eps)).mean())}


def t_quantile_975(df: int) -> float:
    """Student's t 0.975 quantile (two-sided 95%), df >= 1."""
    table = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262,
             10: 2.228, 15: 2.131, 20: 2.086, 30: 2.042}
    if df in table:
        return table[df]
    if df > 30:
        return 1.96 + 2.4 / df
    lo = max(k for k in table if k < df)
    hi = min(k for k in table if k > df)
    return table[lo] + (table[hi] - table[lo]) * (df - lo) / (hi - lo)


def ci95(std: float, n: int) -> float:
    """Half-width of the 95% confidence interval of a mean of n values with sample std `std`."""
    return float("nan") if n < 2 else t_quantile_975(n - 1) * std / n ** 0.5


def fit_rate(spp, means, stds=None, n: int = 1) -> dict:
    """Convergence rate: slope of log(error) against log(spp) with its standard error.

    Weighted least squares with the delta-method variance of log(mean over n seeds),
    σ² = (std / (mean √n))²; the standard error is scaled up by √(χ²/dof) when the points
    scatter more than their error bars say (and is the residual one without error bars).
    Returns {slope, slope_se, points}.
    """
    import math
    pts = [(math.log(s), math.log(m), (sd / (m * math.sqrt(n))) if (stds is not None and n > 1 and m > 0) else None)
           for s, m, sd in zip(spp, means, stds if stds is not None else [None] * len(spp)) if m > 0]
    k = len(pts)
    if k < 2:
        return {"slope": float("nan"), "slope_se": float("nan"), "points": k}
    weighted = all(p[2] for p in pts)
    w = [1 / p[2] ** 2 if weighted else 1.0 for p in pts]
    W = sum(w)
    xm = sum(wi * p[0] for wi, p in zip(w, pts)) / W
    ym = sum(wi * p[1] for wi, p in zip(w, pts)) / W
    sxx = sum(wi * (p[0] - xm) ** 2 for wi, p in zip(w, pts))
    if sxx == 0:
        return {"slope": float("nan"), "slope_se": float("nan"), "points": k}
    b = sum(wi * (p[0] - xm) * (p[1] - ym) for wi, p in zip(w, pts)) / sxx
    chi2 = sum(wi * (p[1] - ym - b * (p[0] - xm)) ** 2 for wi, p in zip(w, pts))
    dof = k - 2
    if weighted:
        se = math.sqrt(1 / sxx) * (max(1.0, math.sqrt(chi2 / dof)) if dof > 0 else 1.0)
    else:
        se = math.sqrt(chi2 / dof / sxx) if dof > 0 else float("nan")
    return {"slope": b, "slope_se": se, "points": k}


def time_to_error(seconds, errors, target: float):
    """Seconds needed to reach `target` error, interpolated log-log between the two measured
    points that bracket it (None when no pair does: not extrapolated)."""
    import math
    pts = sorted(zip(seconds, errors))
    for (t0, e0), (t1, e1) in zip(pts, pts[1:]):
        if min(e0, e1) <= target <= max(e0, e1) and e0 > 0 and e1 > 0 and t0 > 0 and t1 > 0:
            if e0 == e1:
                return t0
            f = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(t0) + f * (math.log(t1) - math.log(t0)))
    return None
