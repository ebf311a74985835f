"""Ahead-of-time packages of the fused stages (torch.export + AOTInductor), cached on disk.

torch.compile re-traces a stage with dynamo in every new process: ~11 s for the path tracer's
three stages even with inductor's disk cache warm, longer than many whole renders. A package is
the stage exported once (`torch.export`, batch size dynamic) and compiled by AOTInductor into a
shared library; a later process loads it in milliseconds and calls it with plain tensors.

A trace bakes in everything that is not a tensor argument: the scene's tensors (as constants)
and Python settings, the stage's code and the code it calls, the non-tensor arguments. So a
package's key hashes all of them (`stage_key`):

- the stage (module and name), the source of every mcrender module and of every other module
  whose classes the scene holds (a research plugin that is edited gets a new package);
- the scene's content (`fingerprint`): every tensor's dtype, shape and values, every Python
  setting reachable from it (a study that changes an albedo gets a new package);
- the arguments' structure: which leaves are tensors (dtype, trailing shape, batched or not)
  and the values of the others (technique names, flags, MIS options);
- torch's version and the device.

Packages live in MCRENDER_AOT_DIR (default ~/.cache/mcrender/aot), one `<key>.pt2` (the
library) and one `<key>.out` (the structure of the outputs) each, written atomically. The
directory is kept under MCRENDER_AOT_MAX_MB (default 2048 MB; a package is ~2 MB): after each
build the least recently used packages go (`prune`; `mcrender cache` shows and clears it). A stage
that cannot be exported (a data-dependent Python branch, an operator AOTInductor lacks) is
reported and runs through torch.compile instead (see mcrender.fused).

The stages' contract for this: arguments are tensors, dataclasses / (named) tuples / lists /
dicts of them, and plain Python values; the scene comes first; a `Slot` (the sampler's address
of each row) does not enter a stage (random numbers are drawn outside), so it is passed as None.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import os
import pickle
import sys
import tempfile
import time
import warnings
from pathlib import Path
from types import CodeType, FunctionType, ModuleType
from typing import Callable, Optional

import numpy as np
import torch

from . import components

FORMAT = 2  # bump when the package layout or the flattening changes

# How a stage can be compiled: (split its small rows into components, mcrender.components;
# inductor options). Which is fastest depends on the stage and the scene. Measured on the 2-core
# AVX-512 CPU (ns per row, by the builds' own timing, 2026-12-13), plain / split / split-vec /
# split-256 / split-scalar: the Cornell box's three stages 75 / - / 103 / 83 / 58, 149 / - / 102
# / 85 / 105, 70 / - / 55 / 56 / 71 (sum 294 plain, 233 split-scalar); the Veach scene's five
# 19 / 49 / 49 / 32 / 22, 44 / 35 / 44 / 32 / 34, 196 / 153 / 179 / 156 / 119, 48 / 60 / 77 / 66
# / 42, 34 / 46 / 46 / 34 / 22 (sum 339 plain, 239 split-scalar). With the rows split, most
# loads of a loop are strided (rows of 3 read per component), which inductor's vector code
# gathers lane by lane; scalar code loads them as they are. So without clang the CPU's default
# is `split-scalar`, one build (with clang++, `split-clang`: README, Speed); `plain` is built
# instead where it does not build or does not agree with the eager stage (said with a
# warning). MCRENDER_AOT_VARIANTS=all (or a list of names) makes a build compile each variant named, time them on the build's own inputs and keep the
# fastest (each variant is a whole build, ~15 s per stage: for studies that render a scene many
# times; the choice is stored with the package).

# (inductor fuses at most `max_fusion_size` operations into one loop, 64 by default: the Cornell
# box's vertex stage was three loops over the rows, the first writing 19 values a row that the
# third read back. split-scalar and split-clang fuse up to FUSION_SIZE: one loop. Alternated in
# one process, the vertex stage took 0.78-0.87 of its time with split-clang (whose vectors are
# then not interleaved: clang_simd's flags) and 0.89-0.90 with split-scalar; the Veach scene's
# light stage 0.89-0.97 and 0.99 (README, Speed); the images the same bits in every comparison.)
FUSION_SIZE = 4096
VARIANTS = {
    "plain": (False, {}),
    "split": (True, {}),
    # (inductor's heuristic leaves a loop scalar when many of its loads are strided; with the
    # rows split, vectorizing it anyway pays in some stages)
    "split-vec": (True, {"cpp.enable_tiling_heuristics": False}),
    # (the same with 256-bit vectors: fewer lanes gathered per strided load)
    "split-256": (True, {"cpp.simdlen": 256, "cpp.enable_tiling_heuristics": False}),
    # (no vector code: inductor's invalid vector ISA, the C compiler's own code; loops of up to
    # FUSION_SIZE operations)
    "split-scalar": (True, {"cpp.simdlen": 1, "max_fusion_size": FUSION_SIZE}),
    # (the same code compiled by clang into vector code, on torch's OpenMP threads:
    # mcrender.clang_simd; the CPU's default where clang++ is found)
    "split-clang": (True, {"cpp.simdlen": 1, "max_fusion_size": FUSION_SIZE}),
}
CLANG = {"split-clang"}  # variants built by mcrender.clang_simd's compiler and code generation
DEFAULT_CPU = "split-scalar"  # what a CPU build compiles without MCRENDER_AOT_VARIANTS ...
DEFAULT_CPU_CLANG = "split-clang"  # ... where mcrender.clang_simd finds clang++ (README, Speed)
FALLBACK = "plain"            # built where none of the variants asked for built and agreed (after
                              # DEFAULT_CPU, where the default split-clang did not)
TIMING_ROUNDS = 5  # calls of each variant, alternated, on the build's inputs (the minimum counts)
TIMING_ROWS = 1 << 16  # a smaller batch is repeated to this many rows for the timing (call
                       # overheads would decide otherwise)
AGREE_FRACTION = 1e-3  # a variant is dropped when more of an output's entries than this differ
                       # from the eager stage's beyond float32 rounding ...
AGREE_ROWS = 4  # ... and lie in more rows than this: in a small build batch one lane whose
                # value rounds the other way is more than AGREE_FRACTION (the Cornell-with-sphere
                # test scene, 197 rows: two inactive shadow rays between nearly coplanar points,
                # tmax -1 and contribution 0, pointed elsewhere in split-scalar, which was dropped
                # for the unrewritten graph, a second whole build); at most one row in
AGREE_ROWS_PER = 50  # this many (an output of a few rows, or a number, is checked entry by entry)


def _build_options() -> dict:
    """Inductor options of every build: kernels read the thread count at run time (mcrender.threads
    changes it on a shared machine); the C++ wrapper, which only allocates buffers and calls the
    kernels, compiles at -O0 without line tables (the kernels keep -O3). Per stage of the
    Cornell box, 2-core AVX2 CPU: the wrapper's g++ 11.6 -> 7.1 s of a ~40 s build; a render's
    120 package calls are no slower (see README, Speed). Options this torch lacks are left out."""
    import torch._inductor.config as inductor_config
    opts = {"cpp.dynamic_threads": True}
    aoti = inductor_config.aot_inductor
    if hasattr(aoti, "compile_wrapper_opt_level"):
        opts["aot_inductor.compile_wrapper_opt_level"] = "O0"
    if hasattr(aoti, "enable_line_tables"):
        opts["aot_inductor.enable_line_tables"] = False
    return opts


def variants(device: Optional[torch.device] = None) -> list:
    """The variants a build compiles and times: MCRENDER_AOT_VARIANTS, comma-separated names of
    VARIANTS or `all`; by default on the CPU (and with no device named) DEFAULT_CPU_CLANG where
    clang++ is found (mcrender.clang_simd.compiler), else DEFAULT_CPU; `plain` elsewhere. On
    devices other than the CPU the first named is built (the choice exists for the CPU's code
    generation; nothing was measured elsewhere)."""
    from .errors import ConfigError
    raw = os.environ.get("MCRENDER_AOT_VARIANTS", "").strip().lower()
    names = [v.strip() for v in raw.split(",") if v.strip()]
    if names == ["all"]:
        names = list(VARIANTS)
    bad = [v for v in names if v not in VARIANTS]
    if bad or len(set(names)) != len(names):
        raise ConfigError(f"MCRENDER_AOT_VARIANTS must be 'all' or distinct names of "
                          f"{', '.join(VARIANTS)}, got {raw!r}")
    if device is not None and device.type != "cpu":
        return names[:1] or ["plain"]
    if names:
        return names
    from . import clang_simd
    return [DEFAULT_CPU_CLANG if clang_simd.compiler() is not None else DEFAULT_CPU]


def cache_dir() -> Path:
    d = os.environ.get("MCRENDER_AOT_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "mcrender", "aot")
    return Path(d)


# ------------------------------------------------------------------------------------------
# flattening: stage arguments and results <-> (spec, tensor leaves)
# ------------------------------------------------------------------------------------------
_SLOT: list = []  # (mcrender.samplers.base.Slot, imported at the first flatten: no import cycle)
_FIELDS: dict = {}  # dataclass type -> its field names (dataclasses.fields per call cost ~5 µs)


def _skipped(x) -> bool:
    if not _SLOT:
        from .samplers.base import Slot
        _SLOT.append(Slot)
    return isinstance(x, _SLOT[0])


def flatten(x, leaves: list, consts: Optional[list] = None):
    """The structure of x with its tensors appended to `leaves` (in order). Specs are tuples:
    ('T',) a tensor leaf, ('C', value) a plain value, ('NT'|'DC', type, children) named tuples
    and dataclasses, ('L'|'U', children) lists and tuples, ('D', keys, children) dicts.
    consts: where given, the plain values and dict keys are appended to it too (in order:
    `args_key` tells True from 1 and -0.0 from 0.0 by them, which compare equal inside a spec).
    (Every fused stage call flattens its arguments: the checks go from the commonest kind.)"""
    if torch.is_tensor(x):
        leaves.append(x)
        return ("T",)
    if x is None or isinstance(x, (bool, int, float, str)):
        if consts is not None:
            consts.append(x)
        return ("C", x)
    names = _FIELDS.get(type(x))
    if names is not None:
        return ("DC", type(x), tuple((f, flatten(getattr(x, f), leaves, consts)) for f in names))
    if _skipped(x):
        return ("C", None)
    if isinstance(x, tuple) and hasattr(x, "_fields"):
        return ("NT", type(x), tuple(flatten(v, leaves, consts) for v in x))
    if isinstance(x, (tuple, list)):
        return ("U" if isinstance(x, tuple) else "L", tuple(flatten(v, leaves, consts) for v in x))
    if isinstance(x, dict):
        if consts is not None:  # (the keys too: {1: t} and {True: t} compare equal)
            consts.extend(x.keys())
        return ("D", tuple(x.keys()), tuple(flatten(v, leaves, consts) for v in x.values()))
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        names = _FIELDS[type(x)] = tuple(f.name for f in dataclasses.fields(x))
        return ("DC", type(x), tuple((f, flatten(getattr(x, f), leaves, consts)) for f in names))
    raise TypeError(f"a fused stage's argument or result of type {type(x).__qualname__} cannot be flattened")


def unflatten(spec, leaves):
    """Inverse of `flatten` (leaves: an iterator over the tensors)."""
    tag = spec[0]
    if tag == "T":
        return next(leaves)
    if tag == "C":
        return spec[1]
    if tag == "NT":
        return spec[1](*(unflatten(s, leaves) for s in spec[2]))
    if tag == "DC":
        obj = object.__new__(spec[1])  # (frozen dataclasses: set the fields directly)
        for name, s in spec[2]:
            object.__setattr__(obj, name, unflatten(s, leaves))
        return obj
    if tag in ("U", "L"):
        items = [unflatten(s, leaves) for s in spec[1]]
        return tuple(items) if tag == "U" else items
    if tag == "D":
        return dict(zip(spec[1], (unflatten(s, leaves) for s in spec[2])))
    raise ValueError(f"bad spec tag {tag!r}")


def is_data(x) -> bool:
    """Whether x flattens into tensors and plain values (else it is a stage's context)."""
    try:
        flatten(x, [])
        return True
    except TypeError:
        return False


def _spec_text(spec) -> str:
    """A deterministic text of a spec (types by their qualified names)."""
    def txt(s):
        tag = s[0]
        if tag == "T":
            return "T"
        if tag == "C":
            return f"C{type(s[1]).__name__}:{s[1]!r}"
        if tag in ("NT", "DC"):
            t = s[1]
            kids = s[2] if tag == "NT" else tuple(f"{n}={txt(c)}" for n, c in s[2])
            kids = tuple(txt(c) for c in kids) if tag == "NT" else kids
            return f"{tag}<{t.__module__}.{t.__qualname__}>(" + ",".join(kids) + ")"
        if tag in ("U", "L"):
            return tag + "(" + ",".join(txt(c) for c in s[1]) + ")"
        return "D(" + ",".join(f"{k!r}:{txt(c)}" for k, c in zip(s[1], s[2])) + ")"
    return txt(spec)


# ------------------------------------------------------------------------------------------
# keys: code, scene content, arguments
# ------------------------------------------------------------------------------------------
_file_hashes: dict = {}


def _file_hash(path: str) -> str:
    st = os.stat(path)
    k = (path, st.st_mtime_ns, st.st_size)
    if k not in _file_hashes:
        _file_hashes[k] = hashlib.blake2b(Path(path).read_bytes(), digest_size=16).hexdigest()
    return _file_hashes[k]


_sources: list = []  # mcrender's own source files: (name relative to the package, path), listed once


def code_hash(modules=()) -> str:
    """Hash of mcrender's sources, of the given other modules' files, and of torch's version.
    (The package's files are listed once per process, ~1.3 ms of pathlib's walk saved at each of
    a render's calls; each file is still checked for an edit by `_file_hash`.)"""
    root = Path(__file__).resolve().parent
    if not _sources:
        _sources.extend((str(p.relative_to(root)), str(p)) for p in sorted(root.rglob("*.py")))
    h = hashlib.blake2b(digest_size=16)
    h.update(f"{FORMAT}|{torch.__version__}|{sys.version_info[:2]}".encode())
    for rel, p in _sources:
        try:
            h.update(f"{rel}:{_file_hash(p)}".encode())
        except FileNotFoundError:  # (removed since it was listed: left out, as a fresh walk would)
            continue
    for name in sorted(set(modules)):
        mod = sys.modules.get(name)
        f = getattr(mod, "__file__", None)
        if f and not Path(f).resolve().is_relative_to(root) and os.path.exists(f):
            h.update(f"{name}:{_file_hash(f)}".encode())
    return h.hexdigest()


def _tensor_digest(x: torch.Tensor) -> bytes:
    """Digest of a tensor's bytes. (Not remembered between renders: a change through `.data`
    or a shared numpy view bumps no version counter, and a stale digest would load a package
    with the old values; hashing costs ~0.1 s per 100 MB.)"""
    t = x.detach()
    return hashlib.blake2b(t.cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes(),
                           digest_size=16).digest()


def fingerprint(obj) -> tuple[str, str, set]:
    """(hash of everything a trace could bake in from obj, the same without the tensors'
    values -- its structure --, the modules of the classes met).

    Walks obj's attributes, containers and tensors: tensors by dtype, shape and bytes, plain
    values by repr, classes and functions by name; objects of C extensions (the Embree scene)
    by their type. Shared and cyclic references are hashed once. A class names attributes that
    hold process-specific bookkeeping (ids, caches keyed by them) in `_fingerprint_skip`."""
    h = hashlib.blake2b(digest_size=16)
    hs = hashlib.blake2b(digest_size=16)  # (structure: all but tensor and array values)
    seen: dict = {}
    modules: set = set()

    def put(b: bytes, value: bool = False):
        h.update(b)
        if not value:
            hs.update(b)

    def name_of(t):
        for c in (t.__mro__ if isinstance(t, type) else (t,)):  # (base classes' code counts too)
            modules.add(getattr(c, "__module__", "") or "")
        return f"{getattr(t, '__module__', '')}.{getattr(t, '__qualname__', repr(t))}"

    def walk(x):
        if x is None or isinstance(x, (bool, int, float, complex, str, bytes)):
            put(f"{type(x).__name__}:{x!r};".encode())
            return
        i = id(x)
        if i in seen:
            put(f"ref{seen[i]};".encode())
            return
        seen[i] = len(seen)
        if torch.is_tensor(x):
            put(f"T{x.dtype}{tuple(x.shape)}{x.device.type};".encode())
            if x.numel():
                put(_tensor_digest(x), value=True)
            return
        if isinstance(x, np.ndarray):
            put(f"A{x.dtype}{x.shape};".encode())
            put(np.ascontiguousarray(x).tobytes(), value=True)
            return
        if isinstance(x, (type, FunctionType, ModuleType)) or callable(x) and not hasattr(x, "__dict__"):
            put(f"N{name_of(x) if not isinstance(x, ModuleType) else x.__name__};".encode())
            return
        if isinstance(x, (list, tuple)):
            put(f"{type(x).__name__}[{len(x)}];".encode())
            for v in x:
                walk(v)
            return
        if isinstance(x, (set, frozenset)):
            put(f"set[{len(x)}];".encode())
            for v in sorted(x, key=repr):
                walk(v)
            return
        if isinstance(x, dict):
            put(f"dict[{len(x)}];".encode())
            for k, v in x.items():
                walk(k)
                walk(v)
            return
        put(f"O{name_of(type(x))};".encode())
        state = getattr(x, "__dict__", None)
        skip = getattr(type(x), "_fingerprint_skip", ())
        if state is not None:
            for k in state:
                if k in skip:
                    continue
                put(f".{k}=".encode())
                walk(state[k])
        for k in getattr(type(x), "__slots__", ()):
            if hasattr(x, k):
                put(f".{k}=".encode())
                walk(getattr(x, k))

    walk(obj)
    return h.hexdigest(), hs.hexdigest(), modules


_ARGS_TEXTS: dict = {}  # (spec, its plain values' types and reprs, leaves' metadata) -> key text
_ARGS_TEXTS_MAX = 1 << 12  # (emptied when full: a stage called with ever new constants)


def args_key(args, n: int) -> tuple[str, object, list, list]:
    """(key text, spec, leaves, batched flags) of a stage's arguments (after the scene); n: the
    batch size (leaves whose first dimension is n are batched: dynamic in the package). The text
    is made once per structure, constants and leaf metadata (the Cornell box's stage calls,
    ~30 nodes each: 28 against 40 µs a call; the lookup's key is exact: the constants and dict
    keys enter it with their types and reprs, so True, 1 and 1.0 and -0.0 and 0.0 stay apart; a
    NaN made anew at each call never equals itself, so it only misses)."""
    leaves: list = []
    consts: list = []
    spec = flatten(tuple(args), leaves, consts)
    batched = [t.ndim > 0 and t.shape[0] == n for t in leaves]
    look = (spec, tuple(c if type(c) in (int, str) or c is None else (type(c), repr(c)) for c in consts),
            tuple((t.dtype, b, t.shape[1:] if b else t.shape, t.device.type) for t, b in zip(leaves, batched)))
    text = _ARGS_TEXTS.get(look)
    if text is None:
        meta = ";".join(f"{t.dtype}{'B' if b else tuple(t.shape[:1])}{tuple(t.shape[1:])}{t.device.type}"
                        for t, b in zip(leaves, batched))
        text = _spec_text(spec) + "|" + meta
        if len(_ARGS_TEXTS) >= _ARGS_TEXTS_MAX:
            _ARGS_TEXTS.clear()
        _ARGS_TEXTS[look] = text
    return text, spec, leaves, batched


# ------------------------------------------------------------------------------------------
# packages
# ------------------------------------------------------------------------------------------
class Package:
    """A loaded stage: call it with the flattened argument leaves, get the stage's result."""

    def __init__(self, runner, out_spec, key: str = "", variant: str = "plain"):
        self.runner, self.out_spec, self.key, self.variant = runner, out_spec, key, variant

    def __call__(self, leaves):
        # (contiguous: the library was compiled for the strides of the example inputs)
        out = self.runner([t.contiguous() for t in leaves])
        return unflatten(self.out_spec, iter(out))


def _paths(key: str) -> tuple[Path, Path]:
    d = cache_dir()
    return d / f"{key}.pt2", d / f"{key}.out"


def exists(key: str) -> bool:
    """Whether the package of `key` is on disk."""
    lib, out = _paths(key)
    return lib.exists() and out.exists()


def load(key: str, device: torch.device) -> Optional[Package]:
    """The package of `key` from disk, or None. (The loader is called directly: torch's
    `aoti_load_package` first probes the CPU's vector ISAs by compiling and loading test
    libraries in subprocesses, ~2 s per process, only to compare them with the package's
    metadata; the machine's ISA is part of our key instead, see `machine`.)"""
    lib, out = _paths(key)
    if not (lib.exists() and out.exists()):
        return None
    try:  # (another process may prune it between the test above and the load)
        with open(out, "rb") as f:
            info = pickle.load(f)
        loader = _loader(lib, device)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError):
        if lib.exists() and out.exists():
            raise  # (a package that is there and does not load: the caller reports it)
        return None
    _in_use.add(key)
    touch([key])
    return Package(loader.boxed_run, info["spec"], key, info["variant"])


def _loader(lib: Path, device: torch.device):
    """The loader of a package's library (every variant's kernels, split-clang's too, run on
    torch's OpenMP threads: mcrender.clang_simd)."""
    index = device.index if device.type == "cuda" and device.index is not None else -1
    return torch._C._aoti.AOTIModelPackageLoader(str(lib), "model", False, 1, index)


_in_use: set = set()  # keys of the packages this process loaded (never pruned by it)


def touch(keys) -> None:
    """Mark packages as used now (the `.out` file's mtime is a package's last use, for `prune`)."""
    for key in keys:
        try:
            os.utime(_paths(key)[1])
        except OSError:
            pass


def max_bytes() -> int:
    """The directory's size limit, MCRENDER_AOT_MAX_MB (default 2048)."""
    import math

    from .errors import ConfigError
    v = os.environ.get("MCRENDER_AOT_MAX_MB", "2048")
    try:
        mb = float(v)
    except ValueError:
        mb = math.nan
    if not (math.isfinite(mb) and mb >= 0):
        raise ConfigError(f"MCRENDER_AOT_MAX_MB must be a number of megabytes >= 0, got {v!r}")
    return int(mb * 2 ** 20)


def packages() -> list:
    """[(key, bytes, last use (epoch s))] of the packages on disk, least recently used first."""
    d = cache_dir()
    rows = []
    for lib in d.glob("*.pt2") if d.is_dir() else ():
        out = lib.with_suffix(".out")
        if lib.name.startswith("tmp"):  # (a build in progress, or one a killed process left)
            continue
        try:
            size = lib.stat().st_size + (out.stat().st_size if out.exists() else 0)
            used = out.stat().st_mtime if out.exists() else lib.stat().st_mtime
        except OSError:
            continue
        rows.append((lib.stem, size, used))
    return sorted(rows, key=lambda r: r[2])


def remove(key: str) -> None:
    for p in _paths(key):
        with contextlib.suppress(OSError):
            p.unlink()


def prune(limit: Optional[int] = None, keep=()) -> list:
    """Remove the least recently used packages until the directory holds at most `limit` bytes
    (default `max_bytes()`), never those in `keep` or loaded by this process; also a killed
    build's leftovers (temporary files, a `.out` without its library) older than a day, or all
    of them with limit 0. Returns the removed keys. (Render markers list their packages' keys,
    so a render whose package went is no longer taken as warm: see mcrender.fused.is_warm.)"""
    import time
    limit = max_bytes() if limit is None else limit
    keep = set(keep) | _in_use
    d = cache_dir()
    if not d.is_dir():
        return []
    old = time.time() - (0 if limit == 0 else 86400)
    leftovers = list(d.glob("tmp*.pt2")) + list(d.glob("tmp*.out")) + list(d.glob("renders/*.tmp")) \
        + [o for o in d.glob("*.out") if not o.with_suffix(".pt2").exists() and o.stem not in keep]
    for p in leftovers:
        with contextlib.suppress(OSError):
            if p.stat().st_mtime < old:
                p.unlink()
    rows = packages()
    total = sum(r[1] for r in rows)
    removed = []
    for key, size, _ in rows:
        if total <= limit:
            break
        if key in keep:
            continue
        remove(key)
        total -= size
        removed.append(key)
    return removed


def obtain(key: str, call: Callable, ctx, spec, leaves: list, batched: list):
    """(the package of `key`, whether it was built now): loaded from disk, else built from
    call(ctx, args, kwargs)."""
    pkg = load(key, leaves[0].device)
    if pkg is not None:
        return pkg, False
    return build(key, call, ctx, spec, leaves, batched), True


def export_stage(fn: Callable, scene, spec, leaves: list, batched: list) -> tuple:
    """fn(scene, *args) exported with a dynamic batch size (the leaves' first dimension where
    `batched`): (the ExportedProgram, the example leaves it was traced with, a dict whose "spec"
    is the structure of the outputs)."""
    result_spec: dict = {}

    class Stage(torch.nn.Module):
        def forward(self, *ts):
            args = unflatten(spec, iter(ts))
            out_leaves: list = []
            result_spec["spec"] = flatten(fn(scene, *args), out_leaves)
            return tuple(out_leaves)

    n = torch.export.Dim("n", min=2)
    dyn = tuple({0: n} if b else None for b in batched)
    # (distinct copies: export takes one tensor passed twice -- the path tracer's placeholder
    # flags at depth 0 -- for one input, and the package would read one for the other after)
    example = tuple(t.detach().clone(memory_format=torch.contiguous_format) for t in leaves)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # (torch's own deprecations, not ours)
        # (a failing export prints its partial graph to stderr; the caller reports the error)
        with contextlib.redirect_stderr(io.StringIO()):
            ep = torch.export.export(Stage(), example, dynamic_shapes=(dyn,), strict=False)
    return ep, example, result_spec


def build(key: str, fn: Callable, scene, spec, leaves: list, batched: list) -> Package:
    """Export fn(scene, *args) with a dynamic batch size, compile it with AOTInductor in each of
    the `variants`, keep the fastest on these inputs under `key` and load it."""
    device = leaves[0].device
    names = variants(device)
    ep, example, result_spec = export_stage(fn, scene, spec, leaves, batched)
    lib, out = _paths(key)
    lib.parent.mkdir(parents=True, exist_ok=True)
    tmps: dict = {}   # variant -> its library, built
    errors: dict = {}  # variant -> why it did not build
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # (torch's own deprecations, not ours)
            ref: list = []  # (what the stage computes, eager, to check each variant by)
            best, times = _compile_variants(ep, names, lib.parent, tmps, errors, fn, scene, spec, example,
                                            batched, device, ref)
            # (none built and agreed: split-scalar after the default split-clang, then the
            # unrewritten graph)
            for fallback in ([DEFAULT_CPU] if names == [DEFAULT_CPU_CLANG] else []) + [FALLBACK]:
                if tmps or fallback in names:
                    continue
                best, more = _compile_variants(ep, [fallback], lib.parent, tmps, errors, fn, scene, spec,
                                               example, batched, device, ref)
                times = {**times, **more}
            if not tmps:
                raise errors[names[0]]
            if best not in tmps:
                best = next(iter(tmps))
            for name, exc in errors.items():  # (asked for, not kept: said, not skipped silently)
                warnings.warn(f"mcrender: the {name!r} variant of a stage was not kept ({best!r} is): "
                              f"{type(exc).__name__}: {exc}"[:400], RuntimeWarning)
        fd, tmp_out = tempfile.mkstemp(suffix=".out", dir=lib.parent)
        with os.fdopen(fd, "wb") as f:
            pickle.dump({"spec": result_spec["spec"], "variant": best, "ns_per_row": times,
                         "failed": {k: f"{type(e).__name__}: {e}"[:300] for k, e in errors.items()}}, f)
        os.replace(tmp_out, out)
        os.replace(tmps[best], lib)  # (the library last: a package is complete once it exists)
        del tmps[best]
    finally:
        for tmp in tmps.values():
            if os.path.exists(tmp):
                os.unlink(tmp)
    try:
        prune(keep={key})
    except Exception as exc:  # (housekeeping must not fail a build; the limit is checked before renders)
        warnings.warn(f"mcrender: could not prune the package directory {cache_dir()}: {exc}", RuntimeWarning)
    return load(key, device)


def _compile_variants(ep, names: list, where: Path, tmps: dict, errors: dict, fn, scene, spec, example: tuple,
                      batched: list, device: torch.device, ref: list) -> tuple:
    """Compile the exported stage `ep` in each variant of `names` into a temporary file under
    `where` (tmps: variant -> file; errors: variant -> why it was not kept), check and time them
    where there is a choice or a rewritten graph (`_fastest`), remove those not kept, and return
    (the fastest variant or None, ns per row of each timed)."""
    for name in names:
        split, options = VARIANTS[name]
        fd, tmp = tempfile.mkstemp(suffix=".pt2", dir=where)
        os.close(fd)
        tmps[name] = tmp
        try:
            prog = components.split_program(ep)[0] if split else ep
            with _codegen(name) as more:
                torch._inductor.aoti_compile_and_package(
                    prog, package_path=tmp, inductor_configs={**_build_options(), **options, **more})
        except Exception as exc:  # (another variant may build; none: the first error)
            errors[name] = exc
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            del tmps[name]
    best, times = None, {}
    if len(tmps) > 1 or set(tmps) - {"plain"}:  # (a rewritten graph is always checked)
        if not ref:
            flatten(fn(scene, *unflatten(spec, iter(example))), ref)
        best, times = _fastest(tmps, example, batched, device, ref, errors)
    for name in errors:
        if name in tmps:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmps.pop(name))
    return best, times


@contextlib.contextmanager
def _codegen(name: str):
    """The code generation of variant `name`: for the CLANG variants, clang_simd's (and its
    compiler as an inductor option, yielded); else inductor's own (no options)."""
    if name not in CLANG:
        yield {}
        return
    from . import clang_simd
    cxx = clang_simd.compiler()
    if cxx is None:
        raise RuntimeError(f"the {name!r} variant needs clang++ with OpenMP: {clang_simd.why_not()}")
    with clang_simd.codegen():
        yield {"cpp.cxx": (None, cxx)}


def _fastest(libs: dict, example: tuple, batched: list, device: torch.device, ref: list,
             errors: dict) -> tuple:
    """The variant whose library runs the example fastest (each called TIMING_ROUNDS times,
    alternated, after one untimed call whose outputs are checked against the eager stage's
    `ref`; the minimum counts), and each variant's ns per row. A variant that fails to load or
    run, or disagrees with `ref`, goes to `errors` (and is not timed)."""
    rows = max((t.shape[0] for t, b in zip(example, batched) if b), default=1)
    reps = -(-TIMING_ROWS // rows) if any(batched) else 1
    args = [t.repeat(reps, *[1] * (t.ndim - 1)) if b and reps > 1 else t for t, b in zip(example, batched)]
    runners = {}
    for name, p in libs.items():
        try:
            run = _loader(Path(p), device).boxed_run
            _agrees(run(list(example)), ref)
            runners[name] = run
        except Exception as exc:
            errors[name] = exc
    best = {name: float("inf") for name in runners}
    for r in range(TIMING_ROUNDS + 1):
        for name, run in list(runners.items()):
            try:
                if device.type == "cuda":
                    torch.cuda.synchronize(device)
                t = time.perf_counter()
                run(list(args))  # (boxed_run consumes its list)
                if device.type == "cuda":
                    torch.cuda.synchronize(device)
            except Exception as exc:  # (on the repeated batch: this variant only)
                errors[name] = exc
                del runners[name], best[name]
                continue
            if r:
                best[name] = min(best[name], time.perf_counter() - t)
    times = {name: round(t / (rows * reps) * 1e9, 2) for name, t in best.items()}
    return (min(best, key=best.get) if best else None), times


def _agrees(out: list, ref: list) -> None:
    """Raise ValueError unless each output matches the eager stage's: the same dtypes and
    shapes, and at most AGREE_FRACTION of the entries of each output differ, or they lie in at
    most AGREE_ROWS of its rows (at most one row in AGREE_ROWS_PER; floats: by more than 1e-4
    of their row's largest entry plus 1e-6; NaN only where NaN). A lane whose comparison
    flips by float rounding changes many of its outputs; a wrong rewrite, most lanes."""
    if len(out) != len(ref):
        raise ValueError(f"{len(out)} outputs, the stage has {len(ref)}")
    for i, (x, y) in enumerate(zip(out, ref)):
        if x.dtype != y.dtype or x.shape != y.shape:
            raise ValueError(f"output {i}: {x.dtype}{tuple(x.shape)}, the stage's {y.dtype}{tuple(y.shape)}")
        if x.dtype.is_floating_point:
            scale = y.abs().nan_to_num(0.0, posinf=0.0)
            if y.ndim == 2 and y.shape[1] > 0:
                scale = scale.amax(-1, keepdim=True)
            same = ((x - y).abs() <= 1e-4 * scale + 1e-6) | (x == y) | (x.isnan() & y.isnan())
        else:
            same = x == y
        bad = int((~same).sum())
        if bad <= AGREE_FRACTION * max(1, same.numel()):
            continue
        # (else whole rows: up to AGREE_ROWS of them, at most one in AGREE_ROWS_PER; rows, not
        # entries, so that one wrong column over many rows does not pass)
        rows = same.shape[0] if same.ndim else 0
        if rows and int((~same).reshape(rows, -1).any(1).sum()) <= min(AGREE_ROWS, rows // AGREE_ROWS_PER):
            continue
        raise ValueError(f"output {i}: {bad} of {same.numel()} entries differ from the eager stage's")


_machine: dict = {}


def machine(device: torch.device) -> str:
    """What a compiled library depends on besides its code: the CPU's architecture and
    instruction-set flags (a library built with AVX-512 must not load where it is missing), or
    the GPU's name and compute capability."""
    dev_key = (device.type, device.index or 0) if device.type == "cuda" else device.type
    if dev_key not in _machine:
        import platform
        text = f"{platform.machine()}|{platform.system()}"
        if device.type == "cuda":
            i = device.index or 0
            text += f"|{torch.cuda.get_device_name(i)}|{torch.cuda.get_device_capability(i)}|{torch.version.cuda}"
        else:
            try:
                with open("/proc/cpuinfo") as f:
                    flags = next((ln for ln in f if ln.startswith(("flags", "Features"))), "")
                text += "|" + " ".join(sorted(flags.split(":", 1)[-1].split()))
            except OSError:
                text += "|" + platform.processor()
        _machine[dev_key] = text
    return _machine[dev_key]


def _named_plugin_files(args_text: str) -> str:
    """Hashes of the files of the registered plugins whose names the arguments hold: a stage
    finds some by name at trace time (a research MIS heuristic), so their code enters the key.
    (Only those named: the registries of two processes differ by what each imported.)"""
    from . import registry
    out = []
    for reg in vars(registry).values():
        if isinstance(reg, registry.Registry):
            for name, obj in reg.items():
                if repr(name) not in args_text:
                    continue
                for c in (obj.__mro__ if isinstance(obj, type) else (obj,)):
                    f = getattr(sys.modules.get(getattr(c, "__module__", "") or ""), "__file__", None)
                    if f and os.path.exists(f):
                        out.append(f"{reg.kind}:{name}:{_file_hash(f)}")
    return "|".join(sorted(set(out)))


def scene_keys(scene) -> tuple[str, str]:
    """(the scene's content and the code that can touch it, see the module docstring; the same
    with the structure of the scene in place of its content)."""
    content, structure, modules = fingerprint(scene)
    code = code_hash(modules)
    return tuple(hashlib.blake2b(f"{k}|{code}".encode(), digest_size=16).hexdigest() for k in (content, structure))


def scene_key(scene) -> str:
    """The scene's content and the code that can touch it (see the module docstring)."""
    return scene_keys(scene)[0]


def stage_key(fn: Callable, scene_key: str, args_text: str, device: torch.device) -> str:
    """The key of one stage's package for one scene and one argument structure."""
    h = hashlib.blake2b(digest_size=20)
    h.update(f"{fn.__module__}.{fn.__qualname__}|{scene_key}|{machine(device)}|{args_text}".encode())
    # (the variants a build chooses among: a package built under another setting is not taken
    # for one of this setting, which would silently ignore it)
    h.update(",".join(variants(device)).encode())
    h.update(_named_plugin_files(args_text).encode())
    # the stage's own code (a research stage outside mcrender; a notebook's has no file)
    mod = sys.modules.get(fn.__module__)
    f = getattr(mod, "__file__", None)
    h.update((_file_hash(f) if f and os.path.exists(f) else "").encode())
    code = getattr(fn, "__code__", None)
    if code is not None:
        h.update(_code_digest(code))
    return h.hexdigest()


def _code_digest(code: CodeType) -> bytes:
    """Bytecode, names and constants of a code object, nested ones by their own digest (a code
    object's repr holds its address, which differs between processes)."""
    parts = [code.co_code, repr(code.co_names).encode()]
    for c in code.co_consts:
        parts.append(_code_digest(c) if isinstance(c, CodeType) else repr(c).encode())
    return hashlib.blake2b(b"|".join(parts), digest_size=16).digest()


def render_key(scene_key: str, what: str) -> Path:
    """The marker file of a render setting (scene, integrator, build variants) whose stages all
    have packages."""
    v = ",".join(variants())
    return cache_dir() / "renders" / hashlib.blake2b(f"{scene_key}|{what}|{v}".encode(),
                                                     digest_size=16).hexdigest()
