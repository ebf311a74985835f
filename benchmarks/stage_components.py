"""Why mcrender.components splits (N, 3) rows: one triangle-sampling kernel through torch.compile
in four forms, ns per row (min of 30 calls, 2^18 rows, the machine's threads).

    python benchmarks/stage_components.py

- rows:       written with (N, 3) tensor ops (cross, norm, sum along the row), as the stages are;
- split pass: the same function exported and rewritten by mcrender.components.split_program;
- by hand:    (N,) component math between an (N, 3) load and an (N, 3) store;
- (3, N):     component math on column-major storage (what no stage has: the upper bound).

Measured (2-core AVX-512 CPU of the CI kind, torch 2.13.0+cpu, 2026-12-13): rows 15.2, split
pass 8.2, by hand 7.1, (3, N) 1.8 ns per row.
"""
from __future__ import annotations

import time

import torch

from mcrender import components


def rows(a, b, c, u):
    e1, e2 = b - a, c - a
    n = torch.cross(e1, e2, dim=-1)
    n = n / n.norm(dim=-1, keepdim=True)
    p = a + u[:, :1] * e1 + u[:, 1:] * e2
    d = p / p.norm(dim=-1, keepdim=True)
    cos = (n * d).sum(-1, keepdim=True).abs()
    return p, n, d * cos / (p * p).sum(-1, keepdim=True)


def _math(ax, ay, az, bx, by, bz, cx, cy, cz, u0, u1):
    e1 = (bx - ax, by - ay, bz - az)
    e2 = (cx - ax, cy - ay, cz - az)
    nx, ny, nz = e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]
    il = torch.rsqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx * il, ny * il, nz * il
    px, py, pz = ax + u0 * e1[0] + u1 * e2[0], ay + u0 * e1[1] + u1 * e2[1], az + u0 * e1[2] + u1 * e2[2]
    r2 = px * px + py * py + pz * pz
    il = torch.rsqrt(r2)
    dx, dy, dz = px * il, py * il, pz * il
    s = (nx * dx + ny * dy + nz * dz).abs() / r2
    return (px, py, pz), (nx, ny, nz), (dx * s, dy * s, dz * s)


def by_hand(a, b, c, u):
    out = _math(*a.unbind(-1), *b.unbind(-1), *c.unbind(-1), *u.unbind(-1))
    return tuple(torch.stack(v, -1) for v in out)


def column_major(a, b, c, u):  # (3, N) and (2, N) inputs
    return tuple(torch.stack(v) for v in _math(*a, *b, *c, *u))


def ns_per_row(f, args, n):
    g = torch.compile(f, dynamic=True)
    for _ in range(3):
        g(*args)
    ts = []
    for _ in range(30):
        t = time.perf_counter()
        g(*args)
        ts.append(time.perf_counter() - t)
    return min(ts) / n * 1e9


def main():
    torch.manual_seed(0)
    n = 1 << 18
    args = (torch.randn(n, 3), torch.randn(n, 3), torch.randn(n, 3), torch.rand(n, 2))
    dim = torch.export.Dim("n", min=2)

    class M(torch.nn.Module):
        def forward(self, *ts):
            return rows(*ts)

    ep = torch.export.export(M(), args, dynamic_shapes=(({0: dim},) * 4,), strict=False)
    split = components.split_program(ep)[0].module()
    cols = tuple(x.t().contiguous() for x in args)
    for name, f, xs in (("rows", rows, args), ("split pass", split, args), ("by hand", by_hand, args),
                        ("(3, N)", column_major, cols)):
        print(f"{name:12s} {ns_per_row(f, xs, n):6.1f} ns/row")


if __name__ == "__main__":
    main()
