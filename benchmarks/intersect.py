"""Intersection throughput: torch BVH vs brute force vs Embree, on icospheres and 1M random rays.

    python benchmarks/intersect.py [--rays 1000000] [--device cpu] [--skip-1m] [--no-compile]

Prints BVH build time, Mrays/s of closest-hit and occlusion queries for every backend measured in
the same run, and the torch/Embree ratios: the eager torch BVH (stack traversal) and the
torch.compile'd one (threaded traversal, `TorchBVH(compile=True)`; its one-time compilation is
timed separately and excluded from the throughput). Rays start on a sphere of radius 3 around
the mesh and aim at random points inside its bounding box (most hit).
"""
from __future__ import annotations

import argparse
import time

import torch
import trimesh

from mcrender.geometry import embree
from mcrender.geometry.bruteforce import BruteForce
from mcrender.geometry.bvh import TorchBVH
from mcrender.geometry.bvh_build import build_bvh
from mcrender.geometry.threaded_bvh import build_threaded
from mcrender.types import Rays


def rays_for(n, device, seed=0):
    g = torch.Generator().manual_seed(seed)
    o = torch.randn(n, 3, generator=g)
    o = 3 * o / o.norm(dim=-1, keepdim=True)
    t = (torch.rand(n, 3, generator=g) * 2 - 1) * 0.9
    d = t - o
    return Rays.make(o.to(device), (d / d.norm(dim=-1, keepdim=True)).to(device))


def timed(fn, repeat=1, device="cpu"):
    fn()  # warm-up
    if device == "cuda":
        torch.cuda.synchronize()
    t = time.perf_counter()
    for _ in range(repeat):
        out = fn()
    if device == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - t) / repeat, out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rays", type=int, default=1_000_000)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--skip-1m", action="store_true", help="skip the 1M-triangle build timing")
    ap.add_argument("--no-compile", dest="compile", action="store_false",
                    help="skip the torch.compile'd traversal")
    a = ap.parse_args()
    dev = a.device
    print(f"device {dev}, {a.rays} rays, torch {torch.__version__}, threads {torch.get_num_threads()}")
    print(f"{'mesh':>10s} {'tris':>8s} {'build s':>8s} {'torch Mr/s':>11s} {'occl Mr/s':>10s} "
          f"{'brute Mr/s':>11s} {'embree Mr/s':>12s} {'torch/embree':>13s} {'hit %':>6s}"
          + (f" {'c.build s':>9s} {'compiled Mr/s':>14s} {'c.occl Mr/s':>12s} {'compiled/embree':>16s}"
             if a.compile else ""))
    compile_s = []
    for subdiv in (1, 5, 7):
        m = trimesh.creation.icosphere(subdiv)
        tri = torch.tensor(m.vertices[m.faces], dtype=torch.float32, device=dev)
        v0, v1, v2 = tri[:, 0], tri[:, 1], tri[:, 2]
        rays = rays_for(a.rays, dev)
        t0 = time.perf_counter()
        bvh = TorchBVH(v0, v1, v2)
        build = time.perf_counter() - t0
        t_bvh, h = timed(lambda: bvh.intersect(rays), device=dev)
        t_occ, _ = timed(lambda: bvh.occluded(rays), device=dev)
        row = f"{'ico' + str(subdiv):>10s} {len(m.faces):8d} {build:8.2f} {a.rays / t_bvh / 1e6:11.2f} {a.rays / t_occ / 1e6:10.2f}"
        if len(m.faces) <= 100:
            bf = BruteForce(v0, v1, v2)
            t_bf, _ = timed(lambda: bf.intersect(rays), device=dev)
            row += f" {a.rays / t_bf / 1e6:11.2f}"
        else:
            row += f" {'-':>11s}"
        if embree.available() and dev == "cpu":
            eb = embree.EmbreeBackend(v0, v1, v2)
            t_eb, he = timed(lambda: eb.intersect(rays), device=dev)
            row += f" {a.rays / t_eb / 1e6:12.2f} {t_eb / t_bvh:13.3f}"
            assert (he.valid == h.valid).float().mean() > 0.999
        else:
            row += f" {'-':>12s} {'-':>13s}"
        row += f" {100 * float(h.valid.float().mean()):6.1f}"
        if a.compile:
            t0 = time.perf_counter()
            cb = TorchBVH(v0, v1, v2, compile=True)
            c_build = time.perf_counter() - t0
            t0 = time.perf_counter()
            cb.intersect(rays.index(slice(0, 1000))), cb.occluded(rays.index(slice(0, 1000)))
            compile_s.append(time.perf_counter() - t0)
            t_c, hc = timed(lambda: cb.intersect(rays), device=dev)
            t_co, _ = timed(lambda: cb.occluded(rays), device=dev)
            assert (hc.valid == h.valid).float().mean() > 0.9999
            row += f" {c_build:9.2f} {a.rays / t_c / 1e6:14.2f} {a.rays / t_co / 1e6:12.2f}"
            row += f" {t_eb / t_c:16.3f}" if embree.available() and dev == "cpu" else f" {'-':>16s}"
        print(row)
    if compile_s:
        print(f"first-call compilation (closest + any hit): {compile_s[0]:.1f} s, then "
              f"{', '.join(f'{x:.1f}' for x in compile_s[1:])} s (inductor caches kernels on disk)")
    if not a.skip_1m:
        m = trimesh.creation.icosphere(8)  # 1.31M triangles
        tri = torch.tensor(m.vertices[m.faces], dtype=torch.float32)
        t0 = time.perf_counter()
        b = build_bvh(tri[:, 0], tri[:, 1], tri[:, 2])
        print(f"BVH build of {len(m.faces)} triangles: {time.perf_counter() - t0:.2f} s "
              f"({b.lo.shape[0]} nodes, depth {b.depth})")
        if a.compile:
            t0 = time.perf_counter()
            tb = build_threaded(tri[:, 0], tri[:, 1], tri[:, 2])
            print(f"threaded BVH build (one triangle per leaf) of {len(m.faces)} triangles: "
                  f"{time.perf_counter() - t0:.2f} s ({tb.M} nodes)")


if __name__ == "__main__":
    main()
