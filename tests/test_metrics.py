import math

import pytest
import torch

from mcrender import metrics as M


def test_hand_computed_values():
    x = torch.tensor([[[1.0, 2.0, 3.0]]])
    r = torch.tensor([[[1.0, 1.0, 1.0]]])
    assert M.mse(x, r) == pytest.approx((0 + 1 + 4) / 3)
    assert M.rmse(x, r) == pytest.approx(math.sqrt(5 / 3))
    assert M.relmse(x, r) == pytest.approx((0 + 1 / 1.01 + 4 / 1.01) / 3)
    assert M.mape(x, r) == pytest.approx((0 + 1 / 1.01 + 2 / 1.01) / 3)
    a = torch.full((4, 4, 3), 0.5)
    b = a + 0.1
    assert M.psnr(b, a, tonemap="clip") == pytest.approx(20.0)
    assert M.efficiency(0.01, 2.0) == pytest.approx(50.0)


def test_self_comparison():
    img = torch.rand(16, 16, 3) * 3
    assert M.relmse(img, img) == 0 and M.mse(img, img) == 0
    assert math.isinf(float(M.psnr(img, img)))
    assert M.ssim(img, img) == pytest.approx(1.0, abs=1e-6)


def test_nan_is_reported_not_averaged():
    img = torch.rand(8, 8, 3)
    bad = img.clone()
    bad[2, 3, 1] = float("nan")
    bad[0, 0, 0] = float("inf")
    for f in (M.mse, M.relmse, M.psnr, M.ssim):
        with pytest.raises(ValueError, match="2 NaN/Inf"):
            f(bad, img)


@pytest.mark.parametrize("tonemap,rng", [("srgb", None), ("clip", None), (None, 4.0)])
def test_against_scikit_image(tonemap, rng):
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity
    g = torch.Generator().manual_seed(0)
    ref = torch.rand(48, 40, 3, generator=g) * (4.0 if tonemap is None else 1.3)
    x = (ref + 0.15 * torch.randn(48, 40, 3, generator=g)).clamp_min(0)
    T = (lambda t: t) if tonemap is None else (lambda t: M._tonemap(t.double(), tonemap))
    dr = rng or 1.0
    a, b = T(x).numpy(), T(ref).numpy()
    p_sk = peak_signal_noise_ratio(b, a, data_range=dr)
    s_sk = structural_similarity(b, a, data_range=dr, channel_axis=-1, gaussian_weights=True, sigma=1.5,
                                 use_sample_covariance=False, win_size=11)
    assert abs(float(M.psnr(x, ref, tonemap, rng)) - p_sk) < 1e-3
    assert abs(float(M.ssim(x, ref, tonemap, rng)) - s_sk) < 1e-3


def test_metrics_are_differentiable():
    ref = torch.rand(16, 16, 3)
    x = (ref + 0.1).requires_grad_(True)
    (M.relmse(x, ref) + M.ssim(x, ref) + M.psnr(x, ref)).backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
