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
from .distributed import all_gather, barrier, world
from .errors import ConfigError
from .film import Accumulator, ChunkResult, FilmSpec
from .integrators import make_integrator
from .io import write_exr
from .render import DEFAULT_CHUNK, check_estimator, num_chunks, render_chunk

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


class Checkpoint:
    """A reference's progress on disk, shared by every rank of any run.

    state.pt holds the folded prefix: the sums of chunks [0, next) added in chunk order (float64),
    so the result does not depend on how many processes rendered them; chunks/<k>.pt holds a
    finished chunk beyond the prefix (written atomically by the rank that rendered it). Folding
    adds the contiguous run of chunk files after the prefix, in order, and deletes them."""

    def __init__(self, folder: Path, n_pixels: int, film=None):
        self.folder, self.n_pixels, self.film = Path(folder), n_pixels, film
        self.chunks = self.folder / "chunks"
        self.chunks.mkdir(parents=True, exist_ok=True)
        self.state_path = self.folder / "state.pt"
        self.load()

    def load(self):
        if self.state_path.is_file():
            st = torch.load(self.state_path)
            self.acc = Accumulator.from_state(st["acc"])
            self.next, self.seconds, self.chunks_by_rank = st["next"], st["seconds"], st["chunks_by_rank"]
        else:
            self.acc = Accumulator(self.n_pixels, "cpu", moments=True, film=self.film)
            self.next, self.seconds, self.chunks_by_rank = 0, 0.0, {}

    def _file(self, k: int) -> Path:
        return self.chunks / f"{k:09d}.pt"

    def missing(self, total: int) -> list:
        """Chunks neither folded nor waiting in a file, in order."""
        have = {int(p.stem) for p in self.chunks.glob("*.pt")}
        return [k for k in range(self.next, total) if k not in have]

    def save_chunk(self, k: int, part: Accumulator, seconds: float, rank: int, main: bool) -> None:
        """Record finished chunk k. On rank 0, the chunk next in line is folded straight from
        memory (one process never writes chunk files); any other goes to a chunk file."""
        if main and k == self.next:
            self._fold_one(part, seconds, rank)
            self.fold(force_save=True)
            return
        tmp = self._file(k).with_suffix(f".tmp{rank}")
        torch.save({"acc": part.state_dict(), "seconds": seconds, "rank": rank}, tmp)
        os.replace(tmp, self._file(k))  # a crash never leaves a half-written chunk

    def _fold_one(self, part: Accumulator, seconds: float, rank: int) -> None:
        self.acc.merge(part)
        self.seconds += seconds
        self.chunks_by_rank.setdefault(str(rank), []).append(self.next)
        self.next += 1

    def fold(self, force_save: bool = False) -> None:
        """Add the contiguous finished chunk files after the prefix, in chunk order, and save."""
        folded = force_save
        while self._file(self.next).is_file():
            c = torch.load(self._file(self.next))
            self._file(self.next).unlink()
            self._fold_one(Accumulator.from_state(c["acc"]), c["seconds"], c["rank"])
            folded = True
        if folded:
            tmp = self.state_path.with_suffix(".tmp")
            torch.save({"acc": self.acc.state_dict(), "next": self.next, "seconds": self.seconds,
                        "chunks_by_rank": self.chunks_by_rank}, tmp)
            os.replace(tmp, self.state_path)

    def remove(self) -> None:
        self.state_path.unlink(missing_ok=True)
        for p in self.chunks.glob("*"):
            p.unlink()
        self.chunks.rmdir()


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
    check_estimator(scene, integ)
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
    wd = world(scene.device)
    film = FilmSpec.of(scene.camera)
    ck = Checkpoint(d, P, film)
    missing = all_gather(wd, ck.missing(total_chunks))[0]  # rank 0's view, before anyone renders
    if ck.next and wd.main:
        log(f"resuming reference {key}: {total_chunks - len(missing)}/{total_chunks} chunks done")
    mine = wd.share(missing)
    done_now = 0
    bar = None
    if wd.main and (progress or (progress is None and sys.stderr.isatty())):
        from tqdm import tqdm
        bar = tqdm(total=total_chunks, initial=total_chunks - len(missing), unit="chunk", leave=False)
    last_report = time.perf_counter()
    scene.prepare()
    try:
        with torch.no_grad():
            for k in mine:
                if max_chunks is not None and done_now >= max_chunks:
                    break
                t0 = time.perf_counter()
                # independent samples: the reference's variance layer estimates its own noise
                chunk = render_chunk(scene, integ, spp, rseed, chunk_size, k, sampler="independent")
                part = Accumulator(P, "cpu", moments=True, film=film)
                cpu = lambda t: None if t is None else t.cpu()  # noqa: E731
                part.add(ChunkResult(chunk.pix.cpu(), chunk.L.cpu(), chunk.invalid, chunk.stats, cpu(chunk.pos), chunk.first))
                ck.save_chunk(k, part, time.perf_counter() - t0, wd.rank, wd.main)
                done_now += 1
                if bar is not None:
                    bar.update(wd.size)
                elif wd.main and progress is None and time.perf_counter() - last_report > PROGRESS_EVERY_S:
                    last_report = time.perf_counter()
                    log(f"reference {key}: chunk {ck.next}/{total_chunks}, {ck.seconds:.0f} s")
    except KeyboardInterrupt:  # the finished chunks are on disk: a re-run (any number of ranks) resumes
        if bar is not None:
            bar.close()
        raise ReferenceInterrupted(total_chunks - len(ck.missing(total_chunks)), total_chunks, d) from None
    barrier(wd)
    if bar is not None:
        bar.close()
    if wd.main:
        ck.fold()
    barrier(wd)
    if not wd.main:
        ck.load()
    # (every rank has read the folded state before rank 0 may go on and remove it: without this
    # a rank slow to reach its load found state.pt gone, seen once on a loaded 2-core machine)
    barrier(wd)
    if ck.next < total_chunks:  # stopped early (max_chunks): incomplete
        return None, None, {"key": key, "next_chunk": ck.next, "chunks": total_chunks,
                            "done": total_chunks - len(ck.missing(total_chunks))}
    if not wd.main:  # rank 0 writes the outputs; the others read them
        barrier(wd)
        from .io import read_exr
        return read_exr(d / "reference.exr"), read_exr(d / "variance.exr"), json.loads(meta_path.read_text())
    acc = ck.acc
    st = {"seconds": ck.seconds}
    w, h = res
    mean = acc.mean(h, w, torch.float64)
    var = acc.variance_of_mean(h, w)
    meta = {"key": key, "spp": spp, "seed": rseed, "seconds": st["seconds"], "integrator": spec,
            "code_version": __version__, "scene": str(scene_path), "resolution": list(res),
            "chunk_size": chunk_size, "invalid_samples": acc.invalid, "discarded": acc.discarded,
            "world_size": wd.size, "chunks_by_rank": ck.chunks_by_rank,
            "mean_variance_of_mean": float(var.mean())}
    write_exr(d / "reference.exr", mean.float(), meta)
    write_exr(d / "variance.exr", var, meta)
    meta_path.write_text(json.dumps(meta, indent=2))
    ck.remove()
    barrier(wd)
    log(f"reference written: {d}/reference.exr ({spp} spp, {st['seconds']:.1f} s)")
    return mean.float(), var, meta
