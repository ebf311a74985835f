"""Choosing an intersection backend: one contract, several implementations."""
from __future__ import annotations

from torch import Tensor

from ..errors import InputError
from . import embree as _embree
from .bruteforce import BruteForce
from .bvh import TorchBVH

BACKENDS = ("auto", "torch", "bruteforce", "embree")
BRUTE_FORCE_MAX = 16  # triangles: below this a BVH costs more than it saves (measured)


def make_intersector(v0: Tensor, v1: Tensor, v2: Tensor, backend: str = "auto"):
    """Return an object with `intersect(rays) -> Hits` and `occluded(rays) -> (N,) bool`.

    backend: 'auto' (Embree on the CPU when `embreex` is installed; otherwise brute force for
    <= 16 triangles and the torch BVH above), 'torch', 'bruteforce' or 'embree' (CPU only; its
    native loop queries a mesh of a few dozen triangles by all pairs, in C: `allpairs_native`).
    All return identical hits (the tests cross-check them).
    """
    if backend not in BACKENDS:
        raise InputError(f"unknown intersection backend {backend!r}; choose one of {BACKENDS}")
    if backend == "auto":
        if v0.device.type == "cpu" and _embree.available():
            backend = "embree"
        else:
            backend = "bruteforce" if v0.shape[0] <= BRUTE_FORCE_MAX else "torch"
    if backend == "bruteforce":
        return BruteForce(v0, v1, v2)
    if backend == "torch":
        return TorchBVH(v0, v1, v2)
    if not _embree.available():
        raise InputError("backend 'embree' needs the optional package embreex "
                           "(pip install 'mcrender[embree]')")
    if v0.device.type != "cpu":
        raise InputError("backend 'embree' runs on the CPU only")
    return _embree.EmbreeBackend(v0, v1, v2)
