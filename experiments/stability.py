"""Numerical stability on stiff and extreme cases: a sweep of cases with exact answers.

    python experiments/stability.py [--n 200000] [--quick] [--out outputs/stability]

Every case has a closed-form value, so each row reports the relative bias as a z-score (mean
minus exact, over the standard error), relMSE of the per-point estimate, the values discarded
by cause, the tail measures (share of the energy in the top 0.1% of samples, whether the sample
variance settled) and the time:

- light size: a rectangle light of half-size 1e-4 ... 1e3 (times the distance to the receiver)
  at constant power, over a diffuse plane (Lambert's polygon formula);
- light radiance 1e-6 ... 1e8 (linear: the relative error must not change);
- light tilt: the light turned 0° ... 89.9° against the receiver (near-coplanar, grazing);
- scale and translation: the whole configuration scaled by 1e-4 ... 1e4 and moved 1e5 away;
- grazing view: wo at cos θ = 1e-6 ... 1 on a diffuse plane under a constant sky (L = R L_sky);
- roughness: GGX α = 1e-4 ... 1 and Phong n = 1 ... 1e5 under a constant sky with F = 1
  (the reference is the same BSDF's albedo by quadrature of eval, a separate computation);
- albedo: closed furnaces of albedo 0.5 ... 0.999 with both roulette rules (L = Le / (1 - a));
- dielectrics: a glass sphere in a white furnace at IOR 1 + 1e-6 ... 2.4 (lossless: L = L_sky).
"""
import argparse
import csv
import math
import time
from pathlib import Path

import torch

from mcrender.bsdf import Lambertian, Phong, RoughConductor, SmoothDielectric
from mcrender.estimators import estimate_direct
from mcrender.geometry.interaction import error_bound
from mcrender.lights import ConstantEnvironment
from mcrender.render import render
from mcrender.sampler import Sampler
from mcrender.scene import Scene, Shape
from mcrender.scene.shapes import cube, rectangle, sphere
from mcrender.scene.transform import rotate, scale, translate
from mcrender.shading import ShadingPoint
from mcrender.types import Interaction


def GGXConductor(*a, **k):  # the GGX rough conductor (the class defaults to Beckmann, as Mitsuba)
    return RoughConductor(*a, distribution="ggx", **k)


ROOT = Path(__file__).resolve().parents[1]
R = 0.6
DIRECT_ESTIMATORS = ["light_area", "light_solid_angle", "mis_power", "bsdf"]


def points(x, n, normal=(0.0, 0.0, 1.0)):
    p = torch.tensor([x], dtype=torch.float32).expand(n, 3)
    nn = torch.tensor([normal], dtype=torch.float32).expand(n, 3)
    z = torch.zeros(n)
    one = torch.ones(n)
    return Interaction(p=p, ng=nn, ns=nn, uv=torch.zeros(n, 2), t=z, prim=torch.zeros(n, dtype=torch.long),
                       shape=torch.zeros(n, dtype=torch.long), valid=torch.ones(n, dtype=torch.bool),
                       eps=error_bound(one, z, z, p, p, p, nn))  # a point given exactly: its own ulps


def polygon_irradiance(x, n, verts, Le):
    """Lambert's formula for a convex polygon (float64)."""
    x, n = torch.as_tensor(x, dtype=torch.float64), torch.as_tensor(n, dtype=torch.float64)
    v = torch.as_tensor(verts, dtype=torch.float64) - x
    v = v / v.norm(dim=-1, keepdim=True)
    E = 0.0
    for i in range(v.shape[0]):
        a, b = v[i], v[(i + 1) % v.shape[0]]
        g = torch.linalg.cross(a, b)
        E += torch.acos((a * b).sum().clamp(-1, 1)) * (n * g / g.norm()).sum()
    return abs(float(E)) * Le / 2


def direct_case(scene, x, wo, est, n, seed=1, normal=(0.0, 0.0, 1.0)):
    si = points(x, n, normal)
    sp = ShadingPoint.make(si, torch.tensor([wo], dtype=torch.float32).expand(n, 3), scene.material(si))
    t0 = time.perf_counter()
    L = estimate_direct(scene, sp, Sampler(seed), est)[:, 0].double()
    dt = time.perf_counter() - t0
    bad = int((~torch.isfinite(L)).sum())
    L = torch.where(torch.isfinite(L), L, torch.zeros_like(L))
    top = torch.topk(L, max(1, n // 1000)).values.sum() / L.sum().clamp_min(1e-300)
    return L, dt, bad, float(top)


def light_over_plane(half, radiance, tilt_deg=0.0, s=1.0, shift=0.0):
    """A rectangle light of half-size `half` at height 1 facing down (tilted about x), over a
    plane, the whole thing scaled by s and moved by `shift` along x and y."""
    place = translate([shift, shift, 0.0]) @ scale(s)
    m = place @ translate([0.0, 0.0, 1.0]) @ rotate([1, 0, 0], tilt_deg) @ scale([half, half, 1.0])
    # float64 world coordinates: the scene rounds them to float32 in its render frame
    light = rectangle().flipped().to(dtype=torch.float64).transformed(m)
    plane = rectangle().to(dtype=torch.float64).transformed(place @ scale([50.0 * max(half, 1.0), 50.0 * max(half, 1.0), 1.0]))
    scene = Scene([Shape("plane", plane, "plane"), Shape("light", light, "black", torch.full((3,), float(radiance)))],
                  {"plane": Lambertian(R), "black": Lambertian(0.0)})
    corners = (m.double() @ torch.tensor([[-1, -1, 0, 1], [1, -1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1]],
                                         dtype=torch.float64).T).T[:, :3]
    x = (place.double() @ torch.tensor([0.1, 0.05, 0.0, 1.0], dtype=torch.float64))[:3]
    exact = R / math.pi * polygon_irradiance(x.tolist(), [0, 0, 1], corners, radiance)
    return scene, (x - scene.origin).tolist(), exact  # the shading point in the render frame


def row(case, est, L, exact, dt, bad, top, settled=None):
    n = L.numel()
    mean, se = float(L.mean()), float(L.std()) / math.sqrt(n)
    z = (mean - exact) / max(se, 1e-7 * abs(exact), 1e-300)
    relmse = float(((L - exact) ** 2).mean()) / max(exact * exact, 1e-300)
    return {"case": case, "estimator": est, "mean": mean, "exact": exact, "rel_bias": mean / exact - 1 if exact else mean,
            "z": z, "relmse": relmse, "discarded": bad, "top_fraction": top, "settled": settled, "seconds": dt}


def albedo_by_quadrature(b, wo, n=768):
    """∫ f cos dωi by Gauss–Legendre around the mirror direction of wo, with θ' = π u⁴ so that
    lobes as narrow as 1e-4 rad are resolved (a computation separate from any sampling)."""
    import numpy as np
    x, w = np.polynomial.legendre.leggauss(n)
    u, wu = 0.5 * (x + 1), 0.5 * w
    th = math.pi * u ** 4
    jac = 4 * math.pi * u ** 3 * np.sin(th) * wu          # dθ' sin θ' in u-measure
    phi = math.pi * (x + 1)
    wphi = math.pi * w
    T, P = np.meshgrid(th, phi, indexing="ij")
    local = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    from mcrender.sampling.frame import Frame
    wo_t = torch.tensor([wo], dtype=torch.float64)
    r = wo_t * torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64)
    fr = Frame.from_normal(r.expand(local.shape[0], 3))
    wi = fr.to_world(torch.tensor(local))
    f = b.eval_local(wo_t.float().expand(wi.shape[0], 3), wi.float()).double()[:, 0].reshape(n, n)
    weights = torch.tensor(jac)[:, None] * torch.tensor(wphi)[None, :]
    return float((f * weights).sum())


def sweep(n, quick):
    rows = []
    wo = [0.2, -0.3, 0.93]
    sizes = [1e-4, 1e-2, 1.0, 1e3] if quick else [1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 1e2, 1e3]
    for half in sizes:  # constant power: radiance ∝ 1 / area
        scene, x, exact = light_over_plane(half, 1.0 / (4 * half * half))
        for est in DIRECT_ESTIMATORS:
            rows.append(row(f"light half-size {half:g}", est, *((lambda r: (r[0], exact, *r[1:]))(direct_case(scene, x, wo, est, n)))))
    for radiance in ([1e-6, 1.0, 1e8] if quick else [1e-6, 1e-3, 1.0, 1e3, 1e8]):
        scene, x, exact = light_over_plane(0.3, radiance)
        for est in DIRECT_ESTIMATORS:
            rows.append(row(f"radiance {radiance:g}", est, *((lambda r: (r[0], exact, *r[1:]))(direct_case(scene, x, wo, est, n)))))
    for tilt in ([0.0, 89.0, 89.9] if quick else [0.0, 45.0, 80.0, 89.0, 89.9]):
        scene, x, exact = light_over_plane(0.3, 2.0, tilt)
        for est in DIRECT_ESTIMATORS:
            rows.append(row(f"light tilt {tilt:g} deg", est, *((lambda r: (r[0], exact, *r[1:]))(direct_case(scene, x, wo, est, n)))))
    for s, shift in ([(1e-4, 0.0), (1.0, 1e5), (1e4, 0.0)] if quick else
                     [(1e-4, 0.0), (1e-2, 0.0), (1e2, 0.0), (1e4, 0.0), (1.0, 1e3), (1.0, 1e5), (1e-2, 1e2)]):
        scene, x, exact = light_over_plane(0.3, 2.0, 0.0, s, shift)
        for est in DIRECT_ESTIMATORS:
            rows.append(row(f"scale {s:g} shift {shift:g}", est, *((lambda r: (r[0], exact, *r[1:]))(direct_case(scene, x, wo, est, n)))))
    sky = 1.5
    for mu in ([1e-6, 1e-3, 1.0] if quick else [1e-6, 1e-4, 1e-2, 0.1, 1.0]):
        plane = rectangle().transformed(scale([20.0, 20.0, 1.0]).float())
        scene = Scene([Shape("plane", plane, "d")], {"d": Lambertian(R)}, environment=ConstantEnvironment(torch.full((3,), sky)))
        w = [math.sqrt(1 - mu * mu), 0.0, mu]
        for est in ("light", "mis_power", "bsdf"):
            L, dt, bad, top = direct_case(scene, [0.1, 0.0, 0.0], w, est, n)
            rows.append(row(f"grazing view cos {mu:g}", est, L, R * sky, dt, bad, top))
    bsdfs = [(f"ggx alpha {a:g}", GGXConductor(a)) for a in ([1e-4, 1e-2, 1.0] if quick else [1e-4, 1e-3, 1e-2, 0.1, 0.5, 1.0])]
    bsdfs += [(f"phong n {e:g}", Phong(0.0, 1.0, e)) for e in ([1.0, 1e3, 1e5] if quick else [1.0, 10.0, 1e2, 1e3, 1e4, 1e5])]
    for name, b in bsdfs:
        plane = rectangle().transformed(scale([20.0, 20.0, 1.0]).float())
        scene = Scene([Shape("plane", plane, "m")], {"m": b}, environment=ConstantEnvironment(torch.full((3,), sky)))
        w = [math.sqrt(1 - 0.6 ** 2), 0.0, 0.6]
        exact = sky * albedo_by_quadrature(b, w)
        if exact is None:
            continue
        for est in ("light", "mis_power", "bsdf"):
            L, dt, bad, top = direct_case(scene, [0.1, 0.0, 0.0], w, est, n)
            rows.append(row(name, est, L, exact, dt, bad, top))
    for a in ([0.5, 0.99] if quick else [0.5, 0.9, 0.99, 0.999]):
        for rr in ("albedo", "throughput"):
            box = cube("box").flipped()
            from mcrender.camera import PerspectiveCamera, look_at
            cam = PerspectiveCamera(look_at([0.1, 0.2, 0.3], [0.5, -0.3, -1.0], [0, 1, 0]), 80.0, "x", 2, 2)
            scene = Scene([Shape("box", box, "wall", torch.ones(3))], {"wall": Lambertian(a)}, cam)
            spp = max(16, n // 4 // (100 if a > 0.99 else 10 if a > 0.9 else 1))
            t0 = time.perf_counter()
            res = render(scene, {"type": "path", "estimator": "bsdf", "rr": rr, "rr_depth": 0}, spp=spp, seed=2, moments=True)
            dt = time.perf_counter() - t0
            mean = float(res.image.double().mean())
            se = math.sqrt(max(float(res.second_moment.double().mean()) - mean ** 2, 0.0) / res.samples)
            exact = 1 / (1 - a)
            rows.append({"case": f"furnace albedo {a:g} rr {rr}", "estimator": "path bsdf", "mean": mean, "exact": exact,
                         "rel_bias": mean / exact - 1, "z": (mean - exact) / max(se, 1e-12), "relmse": float("nan"),
                         "discarded": res.invalid, "top_fraction": res.tails["top_fraction"],
                         "settled": res.tails["settled"], "seconds": dt})
    for ior in ([1.000001, 1.5] if quick else [1.000001, 1.01, 1.5, 2.4]):
        s = sphere(3, (0.0, 0.0, 0.0), 0.5)
        box = cube("box").flipped().transformed(scale(3.0).float())
        from mcrender.camera import PerspectiveCamera, look_at
        cam = PerspectiveCamera(look_at([0.0, -2.5, 0.3], [0.0, 0.0, 0.0], [0, 0, 1]), 30.0, "x", 8, 8)
        scene = Scene([Shape("box", box, "wall", torch.ones(3)), Shape("glass", s, "glass")],
                      {"wall": Lambertian(0.0), "glass": SmoothDielectric(ior, 1.0)}, cam)
        t0 = time.perf_counter()
        res = render(scene, {"type": "path", "estimator": "mis", "max_depth": 64, "rr": "none"}, spp=max(4, n // 64 // 16),
                     seed=3, moments=True)
        dt = time.perf_counter() - t0
        mean = float(res.image.double().mean())
        se = math.sqrt(max(float(res.second_moment.double().mean()) - mean ** 2, 0.0) / res.samples)
        rows.append({"case": f"glass sphere ior {ior:g} (white furnace)", "estimator": "path mis", "mean": mean,
                     "exact": 1.0, "rel_bias": mean - 1, "z": (mean - 1.0) / max(se, 1e-7), "relmse": float("nan"),
                     "discarded": res.invalid, "top_fraction": res.tails["top_fraction"],
                     "settled": res.tails["settled"], "seconds": dt})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=200_000, help="samples per direct-lighting case")
    ap.add_argument("--quick", action="store_true", help="fewer sweep points")
    ap.add_argument("--out", type=Path, default=ROOT / "outputs" / "stability")
    a = ap.parse_args(argv)
    rows = sweep(a.n, a.quick)
    a.out.mkdir(parents=True, exist_ok=True)
    with open(a.out / "stability.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"{'case':42s} {'estimator':18s} {'rel. bias':>10s} {'z':>8s} {'relMSE':>10s} {'disc.':>6s} "
          f"{'top0.1%':>8s} {'settled':>7s} {'s':>6s}")
    for r in rows:
        flag = "  <-- |z| > 4" if abs(r["z"]) > 4 else ""
        print(f"{r['case']:42s} {r['estimator']:18s} {r['rel_bias']:10.2e} {r['z']:8.2f} {r['relmse']:10.3g} "
              f"{r['discarded']:6d} {r['top_fraction']:8.4f} {str(r['settled']):>7s} {r['seconds']:6.2f}{flag}")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, max(4, len(rows) * 0.12)))
    ax.barh(range(len(rows)), [min(abs(r["z"]), 50) for r in rows],
            color=["C3" if abs(r["z"]) > 4 else "C0" for r in rows])
    ax.set_yticks(range(len(rows)), [f"{r['case']} · {r['estimator']}" for r in rows], fontsize=5)
    ax.axvline(4, color="k", lw=0.5)
    ax.set(xlabel="|z| of the bias (capped at 50)")
    fig.tight_layout()
    fig.savefig(a.out / "stability.png", dpi=130)
    print(f"wrote {a.out}/stability.csv and stability.png")


if __name__ == "__main__":
    main()
