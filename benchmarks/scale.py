"""How render cost grows: triangle count (both backends), emissive triangles, depth, resolution
and spp, and the peak memory of a large render. Cornell box XML, path tracing.

    python benchmarks/scale.py [--quick] [--memory-only] [--memory-spp 256]

Each measurement is one render (after a 1-spp warm-up of the same scene) in this process, eager
(MCRENDER_COMPILE=0 unless set). Triangle counts come from an icosphere (trimesh, subdivided)
standing in the box; emissive triangles from the ceiling light cut into a grid. Peak memory is
the process's peak resident set (ru_maxrss) of a separate process that renders only the
1024x1024 image.
"""
from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "outputs" / "bench" / "scale"
CORNELL = ROOT / "tests" / "data" / "cornell_box.xml"  # (the shared Cornell box, same file)


def write_obj(path: Path, v: np.ndarray, f: np.ndarray):
    with open(path, "w") as fh:
        fh.write("".join(f"v {a:.7g} {b:.7g} {c:.7g}\n" for a, b, c in v))
        fh.write("".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))


def sphere_obj(n_tris: int) -> tuple[Path, int]:
    """An icosphere with about n_tris triangles (20·4^k), radius 0.3, on the floor of the box."""
    import trimesh
    k = max(0, round(np.log(max(n_tris, 20) / 20) / np.log(4)))
    m = trimesh.creation.icosphere(subdivisions=k, radius=0.3)
    p = OUT / f"sphere_{k}.obj"
    if not p.exists():
        write_obj(p, m.vertices + np.array([-0.3, -0.7, -0.2]), m.faces)
    return p, len(m.faces)


def light_obj(n: int) -> tuple[Path, int]:
    """The Cornell light (0.46 x 0.38 at y = 0.99, facing down) as a grid of about n triangles."""
    g = max(1, int(round(np.sqrt(n / 2))))
    xs, zs = np.linspace(-0.23, 0.23, g + 1), np.linspace(-0.19 + 0.01, 0.19 + 0.01, g + 1)
    X, Z = np.meshgrid(xs, zs, indexing="ij")
    v = np.stack([X.ravel(), np.full(X.size, 0.99), Z.ravel()], -1)
    i = np.arange(g)[:, None] * (g + 1) + np.arange(g)[None]
    a, b, c, d = i.ravel(), i.ravel() + 1, i.ravel() + g + 1, i.ravel() + g + 2
    f = np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)])  # normals facing -y
    p = OUT / f"light_{g}.obj"
    if not p.exists():
        write_obj(p, v, f)
    return p, len(f)


def variant(name: str, extra: str = "", light: Path | None = None, depth: int = 8, res: int = 256) -> Path:
    x = CORNELL.read_text()
    x = re.sub(r'name="max_depth" value="\d+"', f'name="max_depth" value="{depth}"', x)
    x = re.sub(r'name="width" value="\d+"', f'name="width" value="{res}"', x)
    x = re.sub(r'name="height" value="\d+"', f'name="height" value="{res}"', x)
    if light is not None:  # the rectangle light becomes an emissive OBJ grid
        m = re.search(r'<shape type="rectangle" id="light">.*?</shape>', x, flags=re.S)
        emitter = re.search(r"<emitter.*?</emitter>", m.group(0), flags=re.S).group(0)
        x = x.replace(m.group(0), f'<shape type="obj"><string name="filename" value="{light}"/>'
                                  f'<ref id="white"/>{emitter}</shape>')
    x = x.replace("</scene>", extra + "</scene>")
    p = OUT / f"{name}.xml"
    p.write_text(x)
    return p


def timed_render(path: Path, spp: int, backend: str = "auto"):
    import torch

    from mcrender.render import render
    from mcrender.scene import load_mitsuba
    t = time.perf_counter()
    scene = load_mitsuba(str(path))
    scene.backend = backend
    scene.prepare(force=True)  # (the intersector of the backend asked for)
    build = time.perf_counter() - t
    render(scene, spp=1, progress=False)
    t = time.perf_counter()
    with torch.no_grad():
        render(scene, spp=spp, progress=False)
    return time.perf_counter() - t, build, scene.intersector.name


def memory_run(spp: int):
    """Child process: the 1024x1024 render alone; prints its peak RSS."""
    from mcrender.render import render
    from mcrender.scene import load_mitsuba
    scene = load_mitsuba(str(variant("mem", res=1024)))
    t = time.perf_counter()
    res = render(scene, spp=spp, progress=False)
    dt = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"1024x1024, {spp} spp, path max_depth 8: {dt:.1f} s, peak RSS {peak:.0f} MiB, "
          f"{res.samples / dt / 1e6:.3f} M samples/s")


def table(title, head, rows):
    print(f"\n{title}\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for r in rows:
        print("| " + " | ".join(f"{c:.3g}" if isinstance(c, float) else str(c) for c in r) + " |")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer sizes")
    ap.add_argument("--memory-only", action="store_true")
    ap.add_argument("--memory-spp", type=int, default=256)
    ap.add_argument("--mem-child", type=int, default=0, help=argparse.SUPPRESS)
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    if a.mem_child:
        return memory_run(a.mem_child)
    subprocess.run([sys.executable, __file__, "--mem-child", str(a.memory_spp)], check=True,
                   env={**os.environ})
    if a.memory_only:
        return
    spp = 4
    # ---- triangles: both backends --------------------------------------------------------
    rows = []
    for n in ([80, 5120, 327680] if a.quick else [80, 1280, 20480, 327680, 1310720]):
        p, nt = sphere_obj(n)
        obj = f'<shape type="obj"><string name="filename" value="{p}"/><ref id="white"/></shape>'
        xml = variant(f"tris_{nt}", obj, res=128)
        row = [nt + 32]
        for backend in ("embree", "torch"):
            dt, build, _ = timed_render(xml, spp, backend)
            row += [dt, build]
        row.append(row[3] / row[1])
        rows.append(row)
    table(f"render time against triangle count (128x128, {spp} spp, path max_depth 8; eager torch BVH)",
          ["triangles", "embree s", "embree load+build s", "torch BVH s", "torch load+build s", "torch / embree"], rows)
    # ---- emissive triangles -------------------------------------------------------------
    rows = []
    for n in ([2, 200, 20000] if a.quick else [2, 20, 200, 2000, 20000]):
        p, nt = light_obj(n)
        dt, _, _ = timed_render(variant(f"lights_{nt}", light=p, res=128), spp)
        rows.append([nt, dt])
    table(f"render time against emissive triangles (128x128, {spp} spp)", ["emissive triangles", "s"], rows)
    # ---- depth, resolution, spp ---------------------------------------------------------
    rows = [[d, timed_render(variant(f"depth_{d}", depth=d, res=128), spp)[0]] for d in (2, 4, 8, 16)]
    table(f"render time against max_depth (128x128, {spp} spp)", ["max_depth", "s"], rows)
    rows = [[r, timed_render(variant(f"res_{r}", res=r), spp)[0]] for r in (64, 128, 256)]
    table(f"render time against resolution ({spp} spp)", ["width = height", "s"], rows)
    rows = [[s, timed_render(variant("spp", res=128), s)[0]] for s in (2, 4, 8, 16)]
    table("render time against spp (128x128)", ["spp", "s"], rows)


if __name__ == "__main__":
    main()
