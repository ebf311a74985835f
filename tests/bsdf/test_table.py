"""BSDFTable: materials of one kind that differ only in their parameters are one evaluation unit
(`BSDF.merge_key`, `BSDF.merge`). For every registered kind that merges, a table of two members
with different parameters and a third material of another kind must answer every query (eval,
pdf, eval_pdf, sample, albedo) as each material alone does on its own points: grouped (eager) and
masked (the compiled dispatch), with gradients reaching each member's own tensors."""
import copy

import pytest
import torch

from mcrender.bsdf import Lambertian, build_bsdf
from mcrender.bsdf import table as table_mod
from mcrender.bsdf.table import BSDFTable
from mcrender.shading import ShadingPoint
from mcrender.types import Interaction

from .test_contract import CASES

N = 4096


def _merging_cases():
    return [(i, s) for i, s in CASES if build_bsdf(s).merge_key() is not None]


def _other(bsdf):
    """A member with every tensor parameter moved inside its range (a different material)."""
    b = build_bsdf(bsdf) if isinstance(bsdf, dict) else copy.deepcopy(bsdf)
    for name, v in b.params().items():
        p = b.param(name)
        lo = 0.0 if p.lo is None else p.lo
        b.set_param(name, lo + (v.detach() - lo) * 0.7)
    return b


def _points(n, gen, mat):
    nrm = torch.tensor([[0.0, 0.0, 1.0]]).expand(n, 3)
    si = Interaction(p=torch.zeros(n, 3), ng=nrm, ns=nrm, uv=torch.rand(n, 2, generator=gen), t=torch.ones(n),
                     prim=torch.zeros(n, dtype=torch.long), shape=torch.zeros(n, dtype=torch.long),
                     valid=torch.ones(n, dtype=torch.bool), eps=torch.zeros(n),
                     dpdu=torch.tensor([[1.0, 0.0, 0.0]]).expand(n, 3))
    wo = torch.randn(n, 3, generator=gen)
    wo = wo / wo.norm(dim=-1, keepdim=True)
    side = torch.where(torch.rand(n, generator=gen) < 0.9, 1.0, -1.0)  # a tenth from below the surface
    wo = torch.cat([wo[:, :2], (wo[:, 2].abs() * side)[:, None]], -1)
    return ShadingPoint.make(si, wo, mat)


def _answers(table, sp, wi, u1, u2):
    s = table.sample(sp, u1, u2)
    f, p = table.eval_pdf(sp, wi)
    return dict(eval=table.eval(sp, wi), pdf=table.pdf(sp, wi), eval_pdf_f=f, eval_pdf_p=p, albedo=table.albedo(sp),
                wi=s.wi, weight=s.weight, spdf=s.pdf, delta=s.is_delta, eta=s.eta)


def _alone(bsdfs, sp, wi, u1, u2):
    """Each material queried alone on its own points, assembled."""
    out = {}
    for k, b in enumerate(bsdfs):
        idx = (sp.mat == k).nonzero()[:, 0]
        vals = _answers(BSDFTable([b]), sp.index(idx), wi[idx], u1[idx], u2[idx])
        for name, v in vals.items():
            out.setdefault(name, torch.zeros((sp.rows,) + v.shape[1:], dtype=v.dtype))[idx] = v
    return out


@pytest.mark.parametrize("masked", [False, True], ids=["grouped", "masked"])
@pytest.mark.parametrize("spec", [s for _, s in _merging_cases()], ids=[i for i, _ in _merging_cases()])
def test_merged_members_answer_as_each_alone(spec, masked, monkeypatch):
    a, b, a2 = build_bsdf(spec), _other(spec), _other(_other(spec))
    c = build_bsdf({"type": "conductor"} if spec["type"] == "diffuse" else {"type": "diffuse"})
    assert a.merge_key() == b.merge_key()
    bsdfs = [a, c, b, _other(c), a2]  # two merged units of different sizes
    table = BSDFTable(bsdfs)
    assert table.masked_evaluations == 2 and table.units.members == [[0, 2, 4], [1, 3]]
    g = torch.Generator().manual_seed(3)
    sp = _points(N, g, torch.randint(0, len(bsdfs), (N,), generator=g))
    wi = torch.randn(N, 3, generator=g)
    wi = wi / wi.norm(dim=-1, keepdim=True)
    u1, u2 = torch.rand(N, generator=g), torch.rand(N, 2, generator=g)
    if masked:  # the compiled dispatch: every unit on every lane, selected per lane
        monkeypatch.setattr(table_mod.torch.compiler, "is_compiling", lambda: True)
    got = _answers(table, sp, wi, u1, u2)
    monkeypatch.undo()
    want = _alone(bsdfs, sp, wi, u1, u2)
    for name in want:
        torch.testing.assert_close(got[name], want[name], rtol=1e-6, atol=1e-7, msg=name)
    # the two members really differ: the first's answers on the second's points are > 1% off
    # (else the test could not see a wrong gather)
    wrong = _alone([a, c, a, _other(c), a2], sp, wi, u1, u2)
    m2 = sp.mat == 2
    for name in ("eval", "weight") if a.has_smooth else ("weight",):
        scale = want[name][m2].abs().max()
        assert (wrong[name][m2] - want[name][m2]).abs().max() > 0.01 * scale > 0, name


def test_gradients_reach_each_member():
    """d Σ eval / d(each member's parameters), merged, equals the members' own gradients."""
    spec = {"type": "roughconductor", "alpha": 0.3, "distribution": "ggx", "eta": [0.2, 0.92, 1.1],
            "k": [3.9, 2.45, 2.14]}
    g = torch.Generator().manual_seed(5)
    sp = _points(N, g, torch.randint(0, 2, (N,), generator=g))
    wi = torch.randn(N, 3, generator=g)
    wi = wi / wi.norm(dim=-1, keepdim=True)

    def grads(merged: bool):
        a, b = build_bsdf(spec), _other(spec)
        ps = [t.requires_grad_() for m in (a, b) for t in m.params().values()]
        if merged:
            val = BSDFTable([a, b]).eval(sp, wi).sum()
        else:
            val = sum(BSDFTable([m]).eval(sp.index((sp.mat == k).nonzero()[:, 0]), wi[sp.mat == k]).sum()
                      for k, m in enumerate((a, b)))
        return torch.autograd.grad(val, ps)

    for x, y in zip(grads(True), grads(False)):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)
        assert x.abs().sum() > 0


def test_what_does_not_merge():
    """Different settings (distribution, Fresnel, IOR), textures and kinds stay units of their own;
    a rough metal's albedo (a table of its own parameters) never merges."""
    rc = lambda **k: build_bsdf({"type": "roughconductor", **k})  # noqa: E731
    t = BSDFTable([rc(alpha=0.1), rc(alpha=0.2, distribution="ggx"), rc(alpha=0.3, material="Au"), rc(alpha=0.05),
                   build_bsdf({"type": "diffuse", "reflectance": {"type": "checkerboard"}}),
                   build_bsdf({"type": "diffuse"}), build_bsdf({"type": "diffuse", "reflectance": 0.2})])
    assert t.units.members == [[0, 3], [1], [2], [4], [5, 6]]
    assert t.albedo_units.members == [[0], [1], [2], [3], [4], [5, 6]]
    # every setting that is not a tensor parameter keeps materials apart
    b = lambda **k: build_bsdf(k)  # noqa: E731
    t = BSDFTable([b(type="plastic"), b(type="plastic", int_ior=1.7), b(type="plastic", nonlinear=True),
                   b(type="plastic", diffuse_reflectance=0.2),
                   b(type="roughplastic"), b(type="roughplastic", alpha=0.3),
                   b(type="roughplastic", sample_visible=False), b(type="roughplastic", diffuse_reflectance=0.1),
                   rc(alpha=0.1), rc(alpha_u=0.1, alpha_v=0.1), rc(alpha=0.1, sample_visible=False),
                   b(type="conductor"), b(type="conductor", material="Au")])
    assert t.units.members == [[0, 3], [1], [2], [4, 7], [5], [6], [8], [9], [10], [11], [12]]
    assert t.albedo_units.members == [[0, 3], [1], [2], [4], [5], [6], [7], [8], [9], [10], [11], [12]]
    # a subclass does not inherit its parent's merge key (it may hold settings of its own)

    class Tinted(Lambertian):
        pass
    t = BSDFTable([Tinted(0.3), Tinted(0.5), Lambertian(0.2)])
    assert t.units.members == [[0], [1], [2]]
    # a setting changed in place, or a material replaced, makes the partition again
    t = BSDFTable([b(type="roughplastic"), b(type="roughplastic", diffuse_reflectance=0.1)])
    assert t.units.members == [[0, 1]]
    t.bsdfs[1].alpha = 0.4
    assert t.units.members == [[0], [1]]
    t.bsdfs[1] = b(type="roughplastic", diffuse_reflectance=0.3)
    assert t.units.members == [[0, 1]]


def test_sampling_fuses_only_without_iterative_samplers():
    """Stages that sample BSDFs fuse only where no material's sampling iterates (Beckmann visible
    normals, or anisotropic Beckmann normals), nested materials included."""
    def fuses(*specs):
        return BSDFTable([build_bsdf(s) for s in specs]).sampling_fuses_well

    diffuse = {"type": "diffuse"}
    assert fuses(diffuse, {"type": "roughconductor", "distribution": "ggx"})
    assert fuses(diffuse, {"type": "roughconductor", "sample_visible": False})
    assert not fuses(diffuse, {"type": "roughconductor"})  # Beckmann, visible normals
    assert not fuses({"type": "roughconductor", "alpha_u": 0.1, "alpha_v": 0.3, "sample_visible": False})
    assert not fuses({"type": "roughplastic"}) and fuses({"type": "roughplastic", "distribution": "ggx"})
    assert not fuses({"type": "roughdielectric"})
    assert not fuses({"type": "blendbsdf", "bsdf_0": diffuse, "bsdf_1": {"type": "roughconductor"}})
    assert BSDFTable([build_bsdf(diffuse), build_bsdf({"type": "roughconductor"})]).fuses_well
    t = BSDFTable([build_bsdf(s) for s in (diffuse, {"type": "roughconductor"}, {"type": "diffuse", "reflectance": 0.1})])
    assert t.describe() == ("2 (diffuse x2 merged, roughconductor); compiled stages: 2 masked evaluations per "
                            "lane; BSDF sampling grouped, one fused stage per unit (a material's sampling iterates)")


def test_masked_albedo_over_many_albedo_units(monkeypatch):
    """Ten GGX metals are one evaluation unit (their stages fuse) but ten albedo units (each
    albedo a table of its own): compiled, albedo() still masks (no data-dependent grouping
    inside a trace) and equals the grouped answer."""
    table = BSDFTable([build_bsdf({"type": "roughconductor", "distribution": "ggx", "alpha": 0.05 + 0.09 * i})
                       for i in range(10)])
    assert len(table.units) == 1 and len(table.albedo_units) == 10 > table_mod.MASKED_MAX
    g = torch.Generator().manual_seed(2)
    sp = _points(N, g, torch.randint(0, 10, (N,), generator=g))
    want = table.albedo(sp)
    monkeypatch.setattr(table_mod.torch.compiler, "is_compiling", lambda: True)
    monkeypatch.setattr(ShadingPoint, "groups", lambda *a: pytest.fail("grouped inside a trace"))
    torch.testing.assert_close(table.albedo(sp), want, rtol=0, atol=0)


def test_grouped_sampling_lets_its_cheap_unit_sample_every_point(monkeypatch):
    """Compiled renders sample a table with an iterating sampler grouped by unit: the largest
    unit whose sampling does not iterate samples every point (no gather) and the other units'
    samples are put into its results. The samples equal each material's alone, bit for bit, as
    the gather-and-scatter of every group; with only iterating units, or a cheap unit of under a
    quarter of the points, there is no base unit; a base unit whose results alias its inputs is
    copied first (the input stays as it was)."""
    rough = [build_bsdf({"type": "roughconductor", "alpha": a}) for a in (0.05, 0.3)]
    diffuse = [build_bsdf({"type": "diffuse", "reflectance": r}) for r in (0.2, 0.7)]
    bsdfs = [diffuse[0], rough[0], diffuse[1], rough[1]]
    table = BSDFTable(bsdfs)
    assert not table.sampling_fuses_well and table.units.members == [[0, 2], [1, 3]]
    g = torch.Generator().manual_seed(8)
    mat = torch.where(torch.rand(N, generator=g) < 0.8, 0, 1) + 2 * torch.randint(0, 2, (N,), generator=g)
    sp = _points(N, g, mat)
    u1, u2 = torch.rand(N, generator=g), torch.rand(N, 2, generator=g)
    monkeypatch.setattr(table_mod.fused, "running", lambda: True)  # (the stages themselves run eager)
    groups = sp.groups(table.units.on(sp.mat.device)[0], len(table.units))
    assert table._base_unit(groups) == 0  # (diffuse: the most points, and it does not iterate)
    calls = []
    unit = table_mod._sample_unit

    def counted(t, u, s, a, b):
        calls.append((u, s.rows))
        return unit(t, u, s, a, b)
    monkeypatch.setattr(table_mod, "_sample_unit", counted)
    got = table.sample(sp, u1, u2)
    assert calls == [(0, N), (1, int((mat % 2 == 1).sum()))]
    monkeypatch.setattr(BSDFTable, "_base_unit", lambda self, groups: None)  # (every group gathered)
    ref = table.sample(sp, u1, u2)
    monkeypatch.undo()
    alone = _alone(bsdfs, sp, sp.wo, u1, u2)
    for name, a, b, c in (("wi", got.wi, ref.wi, alone["wi"]), ("weight", got.weight, ref.weight, alone["weight"]),
                          ("pdf", got.pdf, ref.pdf, alone["spdf"]), ("delta", got.is_delta, ref.is_delta, alone["delta"]),
                          ("eta", got.eta, ref.eta, alone["eta"])):
        assert torch.equal(a, b), name
        torch.testing.assert_close(a, c, rtol=1e-6, atol=1e-7, msg=name)
    iterating = BSDFTable([rough[0], build_bsdf({"type": "roughplastic"})])
    assert len(iterating.units) == 2 and iterating._base_unit([(0, torch.arange(5)), (1, torch.arange(3))]) is None
    # a cheap unit with under a quarter of the points: every group gathered
    assert table._base_unit([(0, torch.arange(24)), (1, torch.arange(76))]) is None
    assert table._base_unit([(0, torch.arange(25)), (1, torch.arange(75))]) == 0
    # the base unit's results aliasing an input (here its pdf is u1 itself): they are copied
    # before the other units' rows are put in, and u1 stays as it was
    def aliasing(t, u, s, a, b):
        vals = list(unit(t, u, s, a, b))
        if u == 0:
            vals[2] = a
        return tuple(vals)
    monkeypatch.setattr(table_mod.fused, "running", lambda: True)
    monkeypatch.setattr(table_mod, "_sample_unit", aliasing)
    u1_before = u1.clone()
    alias = table.sample(sp, u1, u2)
    monkeypatch.undo()
    assert torch.equal(u1, u1_before)
    odd = mat % 2 == 1
    assert torch.equal(alias.pdf[odd], ref.pdf[odd]) and torch.equal(alias.pdf[~odd], u1[~odd])
    x, y = torch.zeros(4), torch.zeros(4, 3)
    assert table_mod._own_buffers([x, y], (torch.ones(2),))
    assert not table_mod._own_buffers([x, x], ()) and not table_mod._own_buffers([x], (x,))
    assert not table_mod._own_buffers([y.T], ())
