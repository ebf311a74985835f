"""CUDA checks: skipped on machines without a GPU."""
import pytest
import torch

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA not available")


@cuda
@pytest.mark.parametrize("traversal", ["stack", "threaded"])
def test_bvh_on_cuda_matches_cpu_bruteforce(traversal):
    from mcrender.geometry.bruteforce import BruteForce
    from mcrender.geometry.bvh import TorchBVH
    from mcrender.types import Rays
    g = torch.Generator().manual_seed(0)
    c = torch.rand(500, 3, generator=g) * 2 - 1
    v0, v1, v2 = (c + 0.3 * torch.randn(500, 3, generator=g) for _ in range(3))
    o = torch.randn(4000, 3, generator=g) * 2
    d = torch.rand(4000, 3, generator=g) - 0.5 - o
    rays = Rays.make(o, d / d.norm(dim=-1, keepdim=True))
    h_cpu = BruteForce(v0, v1, v2).intersect(rays)
    cu = lambda t: t.cuda()  # noqa: E731
    h_gpu = TorchBVH(cu(v0), cu(v1), cu(v2), traversal=traversal).intersect(Rays.make(cu(rays.o), cu(rays.d)))
    assert torch.equal(h_gpu.valid.cpu(), h_cpu.valid)
    m = h_cpu.valid
    assert torch.allclose(h_gpu.t.cpu()[m], h_cpu.t[m], atol=1e-4)


@cuda
def test_cornell_box_renders_on_cuda_like_on_cpu():
    from pathlib import Path

    from mcrender.render import render
    from mcrender.scene import load_scene
    path = Path(__file__).resolve().parents[1] / "configs" / "scenes" / "cornell_box.yaml"
    imgs = {}
    for dev in ("cpu", "cuda"):
        sc = load_scene(path, device=dev)
        sc.camera.width = sc.camera.height = 32
        sc.camera.__post_init__()
        res = render(sc, {"type": "path", "max_depth": 4}, spp=64, seed=dev == "cuda", moments=True)
        imgs[dev] = res
        assert torch.isfinite(res.image).all()
    a, b = imgs["cpu"], imgs["cuda"]
    se = ((a.variance_of_mean().mean() + b.variance_of_mean().cpu().mean()) / (32 * 32)).sqrt()
    assert abs(float(a.image.mean() - b.image.cpu().mean())) < 5 * float(se)
