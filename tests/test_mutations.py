"""Mutation check: each deliberate semantic bug below is monkeypatched in, and the few checks
that target it must fail — proof that the suite catches a 1% error in what it tests.

Each check is a plain function of the test modules that raises AssertionError on failure and
passes on the real code (its own module's tests run it); the checks are statistical at fixed
seeds (see their modules for false-failure probabilities), so a caught mutant is caught
deterministically.
"""
import pytest
import torch

import mcrender.estimators.direct as direct_mod
import mcrender.integrators.path as path_mod
import mcrender.lights.lightset as lightset_mod
from mcrender.bsdf import Lambertian, Phong, RoughConductor
from mcrender.lights import LightSet
from mcrender.sampling.discrete import DiscreteDistribution
from tests.bsdf import test_contract as contract
from tests.bsdf.test_reference_values import check_dielectric, check_values
from tests.estimators.test_precision import (
    check_environment,
    check_furnace,
    check_furnace_roulette,
    check_irradiance,
)


def _scale_output(fn, index=None, factor=1.01):
    """fn with its result (or its result[index]) multiplied by factor."""
    def wrapped(*a, **k):
        out = fn(*a, **k)
        if index is None:
            return out * factor
        out = list(out)
        out[index] = out[index] * factor
        return tuple(out)
    return wrapped


def chi2(spec, deg=30.0):
    return lambda: contract.test_sample_matches_pdf_chi2(spec, deg)


# -- the mutants ---------------------------------------------------------------------------------
def m_eval(cls, attr):
    def apply(mp):
        mp.setattr(cls, attr, _scale_output(getattr(cls, attr)))
    return apply


def m_missing_cosine(mp):
    def eval_no_cos(self, wo, wi):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        return torch.where(ok[:, None], self.reflectance / torch.pi, 0.0)
    mp.setattr(Lambertian, "eval_local", eval_no_cos)


def m_phong_pdf_n_plus_2(mp):
    orig = Phong._pdf

    def pdf(self, ok, lobe, wi):
        p = orig(self, ok, lobe, wi)
        if float(self.exponent.detach()) < 100:
            return p
        # (n + 2) instead of (n + 1) in the lobe's density
        return torch.where(ok, p + self._spec_prob() * lobe.detach() / (2 * torch.pi), p)
    mp.setattr(Phong, "_pdf", pdf)


def m_light_pdf(factor):
    """A consistently wrong light density: pdf × f and weight / f (Le / pdf) for area lights."""
    def apply(mp):
        orig = lightset_mod.sample_triangles

        def sample(*a, **k):
            r = orig(*a, **k)
            return {**r, "pdf": r["pdf"] * factor, "weight": r["weight"] / factor}
        mp.setattr(lightset_mod, "sample_triangles", sample)
    return apply


def m_inverted_jacobian(mp):
    """Area sampling converted to solid angle with cos θy / d² instead of d² / cos θy."""
    orig = lightset_mod.sample_triangles

    def sample(x, v0, v1, v2, radiance, pmf, u, mode):
        r = orig(x, v0, v1, v2, radiance, pmf, u, mode)
        if mode != "area":
            return r
        cos_y = (-(r["n"] * r["wi"]).sum(-1)).clamp_min(1e-12)
        j = (cos_y / r["dist"] ** 2) ** 2  # (cos/d²) / (d²/cos)
        return {**r, "pdf": r["pdf"] * j, "weight": r["weight"] / j[:, None]}
    mp.setattr(lightset_mod, "sample_triangles", sample)


def m_receiver_cosine(mp):
    """The area→solid-angle Jacobian with the receiver's cosine in place of the light's."""
    orig = LightSet.sample_li

    def sample_li(self, si, u_sel, u, mode=None):
        s = orig(self, si, u_sel, u, mode)
        if (mode or self.mode) != "area":
            return s
        cos_y = (-(s.n * s.wi).sum(-1)).clamp_min(1e-12)
        cos_x = (si.ns * s.wi).sum(-1).abs().clamp_min(1e-12)
        j = cos_y / cos_x
        return type(s)(s.wi, s.weight / j[:, None], s.pdf * j, s.dist, s.is_delta, s.p, s.n)
    mp.setattr(LightSet, "sample_li", sample_li)


def m_mis_counts_off_by_one(mp):
    def wrap(fn):
        def w(*, count=1.0, **k):
            return fn(count=count + 1, **k)
        return w
    mp.setattr(direct_mod, "mis_weight", wrap(direct_mod.mis_weight))
    mp.setattr(path_mod, "mis_weight", wrap(path_mod.mis_weight))


def m_roulette_without_division(mp):
    def roulette(β, q, u):
        return β, u < q
    mp.setattr(path_mod, "roulette", roulette)


def m_selection_pmf(mp):
    mp.setattr(DiscreteDistribution, "pmf", _scale_output(DiscreteDistribution.pmf, factor=1.02))


def m_conductor_fresnel(mp):
    import mcrender.bsdf.conductor as cond
    mp.setattr(cond, "fresnel_conductor", _scale_output(cond.fresnel_conductor))


def m_dielectric_fresnel(mp):
    import mcrender.bsdf.dielectric as diel
    orig = diel.fresnel_dielectric

    def fresnel(cos_i, eta):
        F, cos_t, eta_ti = orig(cos_i, eta)
        return (F * 1.01).clamp(0, 1), cos_t, eta_ti
    mp.setattr(diel, "fresnel_dielectric", fresnel)


def m_point_falloff(mp):
    """Point lights with intensity × 1.01 (equivalently, a 1% error in the 1/d² falloff)."""
    import mcrender.lights.lightset as ls
    orig = ls.sample_points
    mp.setattr(ls, "sample_points", lambda x, pos, inten, pmf: orig(x, pos, inten * 1.01, pmf))


def m_environment_pdf(mp):
    """The environment's density × 1.01 (and its weight / 1.01, consistently)."""
    from mcrender.lights import ConstantEnvironment
    orig = ConstantEnvironment.sample

    def sample(self, u, pmf):
        r = orig(self, u, pmf)
        return {**r, "pdf": r["pdf"] * 1.01, "weight": r["weight"] / 1.01}
    mp.setattr(ConstantEnvironment, "sample", sample)


def _point_light_check():
    from tests.estimators.test_direct import test_multi_sample_counts_and_delta_lights
    test_multi_sample_counts_and_delta_lights()


DIFFUSE = {"type": "diffuse", "reflectance": [0.2, 0.5, 0.8]}
PHONG = {"type": "phong", "diffuse_reflectance": 0.3, "specular_reflectance": 0.6, "exponent": 100.0}
GGX = {"type": "roughconductor", "alpha": 0.5}  # a registry example: its χ² runs in test_contract

MUTANTS = {
    "diffuse eval x1.01": (m_eval(Lambertian, "eval_local"), [lambda: check_values("diffuse")]),
    "diffuse pdf x1.01": (m_eval(Lambertian, "pdf_local"), [lambda: check_values("diffuse"), chi2(DIFFUSE)]),
    "phong eval x1.01": (m_eval(Phong, "_eval"), [lambda: check_values("phong-10")]),
    "phong pdf x1.01": (m_eval(Phong, "_pdf"), [lambda: check_values("phong-10"), chi2(PHONG)]),
    "phong pdf (n+2) for n >= 100": (m_phong_pdf_n_plus_2, [lambda: check_values("phong-300"), chi2(PHONG)]),
    "ggx eval x1.01": (m_eval(RoughConductor, "_eval"), [lambda: check_values("ggx-0.3")]),
    "ggx pdf x1.01": (m_eval(RoughConductor, "_pdf"), [lambda: check_values("ggx-0.3"), chi2(GGX)]),
    "diffuse eval without cosine": (m_missing_cosine, [lambda: check_values("diffuse"),
                                                      lambda: check_irradiance("light_solid_angle")]),
    "light pdf x1.01": (m_light_pdf(1.01), [lambda: check_irradiance("light_solid_angle"),
                                            lambda: check_irradiance("light_area"), lambda: check_furnace("light")]),
    "light pdf x1.05": (m_light_pdf(1.05), [lambda: check_furnace("light")]),
    "area Jacobian inverted": (m_inverted_jacobian, [lambda: check_irradiance("light_area")]),
    "area Jacobian with the receiver's cosine": (m_receiver_cosine, [lambda: check_irradiance("light_area")]),
    "MIS counts off by one": (m_mis_counts_off_by_one, [lambda: check_irradiance("mis_balance"),
                                                        lambda: check_furnace("mis")]),
    "roulette without division by q": (m_roulette_without_division, [lambda: check_furnace_roulette("albedo")]),
    "light selection pmf x1.02": (m_selection_pmf, [lambda: check_irradiance("light_solid_angle"),
                                                    lambda: check_furnace("light")]),
    "conductor Fresnel x1.01": (m_conductor_fresnel, [lambda: check_values("ggx-0.8-fresnel")]),
    "dielectric Fresnel x1.01": (m_dielectric_fresnel, [check_dielectric]),
    "point light intensity x1.01": (m_point_falloff, [_point_light_check]),
    "environment pdf x1.01": (m_environment_pdf, [lambda: check_environment("light"),
                                                  lambda: check_environment("mis_power")]),
}


@pytest.mark.parametrize("name", list(MUTANTS))
def test_every_mutant_is_caught(name, monkeypatch):
    apply, checks = MUTANTS[name]
    with monkeypatch.context() as mp:
        apply(mp)
        failures = []
        for check in checks:
            try:
                check()
            except AssertionError as exc:
                failures.append(str(exc)[:200])
    assert failures, f"mutant '{name}' survived its checks"
