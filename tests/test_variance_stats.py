"""Per-pixel variance layers, reference-corrected errors, confidence intervals, convergence fits,
time to error, robust metrics and FLIP; a study with samplers and a `module:name` heuristic."""
import json
import math

import pytest
import torch

from mcrender import metrics as M
from mcrender.render import render
from mcrender.study import run_study
from tests.helpers import cornell, layer_z, variance_over_seeds


def test_variance_layer_matches_the_variance_over_seeds():
    """The per-pixel variance of the estimate (s²/spp, from one render, averaged over 40 renders)
    against the empirical variance of the pixel values over the 40 seeds: a z-test over pixels of
    the relative difference (each pixel's empirical variance has relative spread √(2/39))."""
    _, est, emp = variance_over_seeds(cornell(12), {"type": "direct", "estimator": "mis_power"}, 8, 40)
    keep = (est > 0).flatten()
    z = lambda layer: layer_z(layer, emp, keep)  # noqa: E731
    assert abs(z(est)) < 4, z(est)
    # the same test sees a layer that forgets Bessel's correction (-1/8 of the variance)
    assert abs(z(est * 7 / 8)) > 4, z(est * 7 / 8)


def test_relative_variance_layer():
    r = render(cornell(4), {"type": "direct", "estimator": "mis_power"}, spp=4, seed=1)
    rv, v, m = r.relative_variance(), r.variance_of_mean(), r.image
    ok = m > 0
    assert torch.allclose(rv[ok], v[ok] / m[ok] ** 2) and bool((rv[~ok] == 0).all())


def test_reference_corrected_mse_is_unbiased():
    """Synthetic images of known variance: test noise σ² = 0.01, reference noise 0.01; the plain
    MSE is twice the test image's error, the corrected one matches it within 4 standard errors."""
    g = torch.Generator().manual_seed(0)
    mu = torch.rand(64, 64, 3, generator=g, dtype=torch.float64) + 0.5
    vals = []
    for _ in range(20):
        x = mu + 0.1 * torch.randn(mu.shape, generator=g, dtype=torch.float64)
        r = mu + 0.1 * torch.randn(mu.shape, generator=g, dtype=torch.float64)
        noise = M.reference_noise(r, torch.full_like(r, 0.01))
        vals.append((float(M.mse(x, r)), float(M.mse(x, r)) - noise["mse"]))
    plain = torch.tensor([v[0] for v in vals])
    corr = torch.tensor([v[1] for v in vals])
    se = float(corr.std()) / math.sqrt(len(vals))
    assert abs(float(corr.mean()) - 0.01) < 4 * se
    assert abs(float(plain.mean()) - 0.02) < 4 * se


def test_confidence_interval_and_t_quantiles():
    assert M.t_quantile_975(2) == pytest.approx(4.303)
    assert M.t_quantile_975(1000) == pytest.approx(1.96, abs=0.01)
    assert M.ci95(1.0, 3) == pytest.approx(4.303 / math.sqrt(3))
    assert math.isnan(M.ci95(1.0, 1))


def test_fit_rate_slope_and_standard_error():
    spp = [4, 16, 64, 256]
    exact = M.fit_rate(spp, [3.0 / s for s in spp])
    assert exact["slope"] == pytest.approx(-1.0)
    # noisy means over n = 4 seeds: the reported standard error matches the spread of slopes
    g = torch.Generator().manual_seed(1)
    slopes, ses = [], []
    for _ in range(300):
        means, stds = [], []
        for s in spp:
            v = (2.0 / s) * (1 + 0.3 * torch.randn(4, generator=g, dtype=torch.float64))
            means.append(float(v.mean()))
            stds.append(float(v.std()))
        f = M.fit_rate(spp, means, stds, 4)
        slopes.append(f["slope"])
        ses.append(f["slope_se"])
    spread = float(torch.tensor(slopes).std())
    assert abs(float(torch.tensor(slopes).mean()) + 1) < 4 * spread / math.sqrt(300)
    assert 0.7 < float(torch.tensor(ses).median()) / spread < 1.6


def test_time_to_error_interpolates_log_log_and_never_extrapolates():
    t = M.time_to_error([1.0, 4.0], [1e-2, 1e-3], 10 ** -2.5)
    assert t == pytest.approx(2.0)
    assert M.time_to_error([1.0, 4.0], [1e-2, 1e-3], 1e-4) is None


def test_robust_metrics_leave_out_fireflies():
    ref = torch.ones(100, 100, 3)
    x = ref.clone()
    x[3, 7] = 1000.0  # one firefly in 10^4 pixels
    assert float(M.mse(x, ref)) > 10
    assert float(M.mse_robust(x, ref)) == 0.0 and float(M.relmse_robust(x, ref)) == 0.0
    x2 = ref + 0.1
    assert float(M.mse_robust(x2, ref)) == pytest.approx(0.01)


def test_flip_metric():
    pytest.importorskip("flip_evaluator")
    g = torch.Generator().manual_seed(2)
    ref = torch.rand(32, 32, 3, generator=g)
    assert float(M.flip(ref, ref)) == 0.0
    small = float(M.flip(ref * 1.02, ref))
    large = float(M.flip(ref * 1.5, ref))
    assert 0 < small < large


USER_HEURISTIC = '''
import torch
from mcrender.estimators.heuristics import finish

def my_weights(q):
    """w_i ∝ q_i^3 (a power heuristic with β = 3)."""
    qf = torch.where(torch.isinf(q), torch.zeros_like(q), q) ** 3
    s = qf.sum(-1, keepdim=True)
    return finish(q, qf / torch.where(s > 0, s, torch.ones_like(s)))
'''


def test_study_with_samplers_and_a_user_heuristic(tmp_path):
    (tmp_path / "my_mod.py").write_text(USER_HEURISTIC)
    scene = tmp_path / "scene.yaml"
    scene.write_text((__import__("pathlib").Path("configs/scenes/cornell_box.yaml")).read_text())
    cfg = tmp_path / "study.yaml"
    cfg.write_text(f"""
name: t
scene: {scene}
resolution: [8, 8]
reference: {{spp: 64, integrator: {{type: direct, estimator: mis_power}}, cache_dir: {tmp_path / 'refs'}}}
seeds: 2
spp: [2, 8]
metrics: [mse, relmse]
settings:
  - {{label: indep, integrator: {{type: direct, estimator: mis_power}}}}
  - {{label: sobol, sampler: sobol, integrator: {{type: direct, estimator: mis_power}}}}
  - {{label: mine, integrator: {{type: direct, estimator: {{preset: mis, heuristic: "my_mod:my_weights"}}}}}}
""")
    rows = run_study(cfg, out=tmp_path / "out", log=lambda *a: None)
    assert {r["sampler"] for r in rows} == {"independent", "sobol"}
    assert all("mse_corrected" in r and "mse_ci95" in r and "efficiency_ci95" in r for r in rows)
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert set(res["convergence"]) == {"indep", "sobol", "mine"}
    assert "slope_se" in res["convergence"]["mine"]["mse"]
    assert set(res["time_to_relmse"]) == {"indep", "sobol", "mine"}


def test_study_refuses_an_unknown_user_object(tmp_path):
    from mcrender.errors import ConfigError
    from mcrender.study import load_config
    (tmp_path / "s.yaml").write_text("scene: x.yaml\nspp: [1]\nsettings:\n  - {label: a, integrator: "
                                     "{type: direct, estimator: {preset: mis, heuristic: 'nomod:w'}}}\n")
    with pytest.raises(ConfigError, match=r"settings\[0\]\.integrator.*nomod"):
        load_config(tmp_path / "s.yaml")
