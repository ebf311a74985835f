"""High-sample reference renders: cached by a hash of scene + settings, checkpointed per chunk.

Chunk k of a render draws its random numbers from Sampler(seed, k) alone, so a reference that
was interrupted after k chunks and resumed is bit-for-bit the one rendered in one go. Reference
seeds live far from the study seeds (REFERENCE_SEED + user seed) so references never share
samples with the renders they judge.

Layout under cache_dir/<key>/: state.pt (running sums, next chunk, elapsed time; rewritten
atomically after every chunk), reference.exr, variance.exr (per-pixel variance of the mean) and
reference.json (spp, seed, time, integrator, code version, scene hash).
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Optional

import torch

from . import __version__
from .errors import ConfigError
from .film import Accumulator, ChunkResult
from .integrators import make_integrator
from .io import write_exr
from .render import DEFAULT_CHUNK, num_chunks, render_chunk

REFERENCE_SEED = 1_000_003
PROGRESS_EVERY_S = 10.0  # a one-line progress report this often when stderr is not a terminal


class ReferenceInterrupted(KeyboardInterrupt):
    """Ctrl-C during a reference: `done` of `total` chunks are checkpointed in `folder`."""

    def __init__(self, done: int, total: int, folder: Path):
        super().__init__(f"{done} of {total} chunks checkpointed in {folder}")
        self.done, self.total, self.folder = done, total, folder


def scene_hash(scene_path: Path) -> str:
    """Hash of the scene file and every file next to it that it names (meshes)."""
    h = hashlib.sha256()
    text = Path(scene_path).read_bytes()
    h.update(text)
    for p in sorted(Path(scene_path).parent.rglob("*")):
        if p.is_file() and p.suffix.lower() in (".obj", ".ply", ".stl", ".glb") and p.name.encode() in text:
            h.update(p.read_bytes())
    return h.hexdigest()


def reference_key(scene_path, integrator: dict, spp: int, seed: int, chunk_size: int, resolution) -> str:
    spec = json.dumps({"scene": scene_hash(scene_path), "integrator": integrator, "spp": spp, "seed": seed,
                       "chunk": chunk_size, "res": resolution, "version": __version__}, sort_keys=True, default=str)
    return hashlib.sha256(spec.encode()).hexdigest()[:16]


def render_reference(scene, scene_path, spp: int, integrator=None, seed: int = 0,
                     chunk_size: int = DEFAULT_CHUNK, cache_dir="outputs/references",
                     max_chunks: Optional[int] = None, progress: Optional[bool] = False, log=print):
    """Render (or load) a reference; returns (image (H, W, 3), variance (H, W, 3), metadata).

    max_chunks: stop after that many new chunks (simulates an interruption; call again to resume).
    Returns None for the image while the reference is incomplete. progress: a bar (True), none
    (False), or None: a bar on a terminal, else a one-line report every PROGRESS_EVERY_S seconds.
    Ctrl-C raises ReferenceInterrupted after the last finished chunk is checkpointed.
    """
    if int(spp) < 1:
        raise ConfigError(f"a reference needs spp >= 1, got {spp}")
    integ = make_integrator(integrator if integrator is not None else scene.integrator)
    spec = integ.describe()
    rseed = REFERENCE_SEED + int(seed)
    res = (scene.camera.width, scene.camera.height)
    key = reference_key(scene_path, spec, spp, rseed, chunk_size, res)
    d = Path(cache_dir) / key
    d.mkdir(parents=True, exist_ok=True)
    meta_path = d / "reference.json"
    if meta_path.is_file():
        from .io import read_exr
        meta = json.loads(meta_path.read_text())
        log(f"reference cached: {d}")
        return read_exr(d / "reference.exr"), read_exr(d / "variance.exr"), meta
    P = res[0] * res[1]
    total_chunks = num_chunks(scene, spp, chunk_size)
    state_path = d / "state.pt"
    if state_path.is_file():
        st = torch.load(state_path)
        acc = Accumulator.from_state(st["acc"])
        log(f"resuming reference {key} at chunk {st['next']}/{total_chunks}")
    else:
        acc = Accumulator(P, "cpu", moments=True)
        st = {"next": 0, "seconds": 0.0}
    done_now = 0
    bar = None
    if progress or (progress is None and sys.stderr.isatty()):
        from tqdm import tqdm
        bar = tqdm(total=total_chunks, initial=st["next"], unit="chunk", leave=False)
    last_report = time.perf_counter()
    scene.prepare()
    try:
        with torch.no_grad():
            while st["next"] < total_chunks:
                if max_chunks is not None and done_now >= max_chunks:
                    return None, None, {"key": key, "next_chunk": st["next"], "chunks": total_chunks}
                t0 = time.perf_counter()
                chunk = render_chunk(scene, integ, spp, rseed, chunk_size, st["next"])
                acc.add(ChunkResult(chunk.pix.cpu(), chunk.L.cpu(), chunk.invalid, chunk.stats))
                st["next"] += 1
                st["seconds"] += time.perf_counter() - t0
                st["acc"] = acc.state_dict()
                tmp = state_path.with_suffix(".tmp")
                torch.save(st, tmp)
                os.replace(tmp, state_path)  # a crash never leaves a half-written checkpoint
                done_now += 1
                if bar is not None:
                    bar.update(1)
                elif progress is None and time.perf_counter() - last_report > PROGRESS_EVERY_S:
                    last_report = time.perf_counter()
                    log(f"reference {key}: chunk {st['next']}/{total_chunks}, {st['seconds']:.0f} s")
    except KeyboardInterrupt:  # the finished chunks are checkpointed: a re-run resumes
        if bar is not None:
            bar.close()
        raise ReferenceInterrupted(st["next"], total_chunks, d) from None
    if bar is not None:
        bar.close()
    w, h = res
    mean = (acc.sum / spp).view(h, w, 3)
    m2 = (acc.sum2 / spp).view(h, w, 3)
    var = ((m2 - mean ** 2).clamp_min(0) * spp / max(spp - 1, 1) / spp).float()
    meta = {"key": key, "spp": spp, "seed": rseed, "seconds": st["seconds"], "integrator": spec,
            "code_version": __version__, "scene": str(scene_path), "resolution": list(res),
            "chunk_size": chunk_size, "invalid_samples": acc.invalid, "discarded": acc.discarded,
            "mean_variance_of_mean": float(var.mean())}
    write_exr(d / "reference.exr", mean.float(), meta)
    write_exr(d / "variance.exr", var, meta)
    meta_path.write_text(json.dumps(meta, indent=2))
    state_path.unlink(missing_ok=True)
    log(f"reference written: {d}/reference.exr ({spp} spp, {st['seconds']:.1f} s)")
    return mean.float(), var, meta
