"""Small scenes built in Python for integrator and estimator tests."""
import torch

from mcrender.bsdf import Lambertian
from mcrender.camera import PerspectiveCamera, look_at
from mcrender.scene import Scene, Shape
from mcrender.scene.shapes import cube, rectangle
from mcrender.scene.transform import matrix
from mcrender.shading import ShadingPoint
from mcrender.types import Interaction


def M(s):
    return matrix([float(x) for x in s.split()]).float()


def furnace(albedo=0.5, Le=1.0, res=4):
    """Inside a closed cube that emits Le everywhere and reflects with albedo a: L = Le / (1 - a)."""
    box = cube("box").flipped()  # normals point inwards: the inside emits and reflects
    cam = PerspectiveCamera(look_at([0.1, 0.2, 0.3], [0.5, -0.3, -1.0], [0, 1, 0]), 80.0, "x", res, res)
    return Scene([Shape("box", box, "wall", torch.full((3,), float(Le)))], {"wall": Lambertian(albedo)}, cam)


def cornell(res=16):
    shapes = [
        Shape("light", rectangle().transformed(M("0.23 0 0 0 0 0 -0.19 0.99 0 0.19 0 0.01 0 0 0 1")), "white",
              torch.tensor([18.387, 13.9873, 6.75357])),
        Shape("floor", rectangle().transformed(M("1 0 0 0 0 0 1 -1 0 -1 0 0 0 0 0 1")), "white"),
        Shape("ceiling", rectangle().transformed(M("1 0 0 0 0 0 -1 1 0 1 0 0 0 0 0 1")), "white"),
        Shape("back", rectangle().transformed(M("1 0 0 0 0 1 0 0 0 0 1 -1 0 0 0 1")), "white"),
        Shape("green-wall", rectangle().transformed(M("0 0 -1 1 0 1 0 0 1 0 0 0 0 0 0 1")), "green"),
        Shape("red-wall", rectangle().transformed(M("0 0 1 -1 0 1 0 0 -1 0 0 0 0 0 0 1")), "red"),
        Shape("small-box", cube().transformed(M("0.2868915 0 -0.08771151 0.335 0 0.3 0 -0.7 0.08771151 0 0.2868915 0.38 0 0 0 1")), "white"),
        Shape("large-box", cube().transformed(M("0.2849098 0 0.09394914 -0.33 0 0.61 0 -0.4 -0.09394914 0 0.2849098 -0.28 0 0 0 1")), "white"),
    ]
    bs = {"white": Lambertian([0.885809, 0.698859, 0.666422]), "red": Lambertian([0.570068, 0.0430135, 0.0443706]),
          "green": Lambertian([0.105421, 0.37798, 0.076425])}
    cam = PerspectiveCamera(M("-1 0 0 0 0 1 0 0 0 0 -1 3.9 0 0 0 1"), 39.3077, "smaller", res, res)
    return Scene(shapes, bs, cam)


def points_on_plane(p, n=None, count=1):
    """Interactions at fixed points p (3,) on a plane with normal n (default +z)."""
    p = torch.as_tensor(p, dtype=torch.float32).reshape(1, 3).expand(count, 3)
    n = torch.tensor([[0.0, 0.0, 1.0]]) if n is None else torch.as_tensor(n, dtype=torch.float32).reshape(1, 3)
    n = n.expand(count, 3)
    z = torch.zeros(count)
    return Interaction(p=p, ng=n, ns=n, uv=torch.zeros(count, 2), t=z, prim=torch.zeros(count, dtype=torch.long),
                       shape=torch.zeros(count, dtype=torch.long), valid=torch.ones(count, dtype=torch.bool),
                       eps=torch.full((count,), 1e-5))


def polygon_irradiance(x, n, verts, Le=1.0):
    """Lambert's formula: irradiance at x (normal n) from a convex polygon of radiance Le,
    E = Le/2 Σ_i θ_i (n · γ_i), θ_i the angle an edge subtends, γ_i its plane's unit normal."""
    x = torch.as_tensor(x, dtype=torch.float64)
    n = torch.as_tensor(n, dtype=torch.float64)
    v = torch.as_tensor(verts, dtype=torch.float64) - x
    v = v / v.norm(dim=-1, keepdim=True)
    E = 0.0
    k = v.shape[0]
    for i in range(k):
        a, b = v[i], v[(i + 1) % k]
        theta = torch.acos((a * b).sum().clamp(-1, 1))
        g = torch.linalg.cross(a, b)
        g = g / g.norm()
        E += theta * (n * g).sum()
    return abs(float(E)) * Le / 2


def shading_points(scene, si, wo):
    """ShadingPoints of interactions si with outgoing directions wo (N, 3)."""
    return ShadingPoint.make(si, wo, scene.material(si))


def variance_over_seeds(scene, integ, spp: int, seeds: int):
    """Renders over `seeds` seeds: (images (S, H, W, 3), the mean variance layer, the empirical
    variance of the pixel values over the seeds), float64."""
    from mcrender.render import render
    imgs, layers = [], []
    for seed in range(seeds):
        r = render(scene, integ, spp=spp, seed=seed)
        imgs.append(r.image.double())
        layers.append(r.variance_of_mean().double())
    imgs = torch.stack(imgs)
    return imgs, torch.stack(layers).mean(0), imgs.var(0)


def layer_z(layer, emp, keep):
    """z of the mean relative difference between a variance layer and the empirical variance,
    over the pixels `keep` (flattened mask)."""
    import math
    d = ((layer - emp) / layer).flatten()[keep]
    return float(d.mean()) / (float(d.std()) / math.sqrt(d.numel()))
