"""Fused shading: the per-bounce tensor stages compiled with torch.compile (inductor).

A bounce of the path tracer is three stages between the ray queries (see
mcrender.integrators.path): *arrive* (the surface interaction, the emission found and its MIS
weight, the shading point), *next-event setup* (light sample, f at its direction, MIS weight,
shadow ray) and *continue* (BSDF sample, throughput, roulette probability, next ray), or where
it can, one stage that calls the three (`_vertex`: a stage called inside another's trace or
warm-up is part of it). Each is one Python function over batched tensors; decorated with
`@fused`, it runs as one inductor graph (C++/OpenMP on the CPU, Triton on the GPU) instead of
~50 whole-array eager ops. Random numbers are drawn outside the stages, so compiled and eager
renders take the same decisions from the same seed.

    MCRENDER_COMPILE=auto   (default) compile renders that need no gradient when packages of
                            their stages are on disk already (a scene rendered compiled
                            before), or when they have at least AUTO_MIN_SAMPLES camera samples
                            on a quiet machine (worth building them); others eager
    MCRENDER_COMPILE=1      compile every render without gradients (and the torch BVH)
    MCRENDER_COMPILE=jit    compile with torch.compile only (no ahead-of-time packages)
    MCRENDER_COMPILE=0      never compile (the eager path, always correct and tested)

Compiled, a stage runs from an ahead-of-time package (mcrender.aot: torch.export and
AOTInductor, batch size dynamic, cached on disk per scene content and code): built once, loaded
by a later process in milliseconds. A stage that cannot be exported runs through
torch.compile(dynamic=True) instead (one graph for every chunk size and depth; dynamo re-traces
it in each new process, inductor's disk cache skips only code generation); `report()` names
the reason. Renders that need gradients always run eager: the backward pass is the tested
eager one.

    $ MCRENDER_COMPILE=1 python my_study.py          # every render (without gradients) compiled
    >>> res = render(scene, spp=64)
    >>> res.compile      # {'mode': 'on', 'active': True, 'compile_s': 21.3, 'graphs': 3, 'calls': 22}

`render()` decides per render (`decide`); `active(on)` runs the stages of research code that
calls an integrator's Li directly compiled or eager.
"""
from __future__ import annotations

import collections
import contextlib
import functools
import os
import threading
import time
import warnings
from typing import Optional

import torch

from .errors import ConfigError

# renders of at least this many camera samples compile under MCRENDER_COMPILE=auto. Measured
# (benchmarks/render_vs_mitsuba.py, 2-core CPU): the Cornell path tracer saves ~1.5 µs per
# sample compiled, and compiling costs ~12 s in a new process with a warm disk cache (dynamo
# re-traces the stages) and ~50 s on a fresh machine: 2^25 samples (e.g. 1024² at 32 spp) pay
# for even the cold compile
AUTO_MIN_SAMPLES = 1 << 25
_ON, _OFF = ("1", "on", "true", "yes"), ("0", "off", "false", "no")
_state = {"active": False, "compile_s": 0.0, "graphs": 0, "calls": 0, "unavailable": None,
          "built": 0, "loaded": 0, "aot_calls": 0, "fallback": {}, "swept": 0, "warm_ups": 0, "scene_keys": None,
          "used": set(), "variants": {}}
# (used: keys of the packages the current render ran; variants: key -> its aot variant)
_packages: dict = {}   # stage key -> loaded aot.Package (this process)
_failed: dict = {}     # stage key -> why it could not be exported or compiled ahead of time
_built_shapes: set = set()  # structure keys of the packages this process built
_warmed: set = set()   # (stage, argument text, id(context)) whose first call was made (see _package)


def _compile_errors() -> tuple:
    """The exceptions with which torch.compile says it cannot compile here (no C++ compiler,
    no Triton, a backend failure) -- not errors raised by the stage's own code."""
    errs = []
    try:
        from torch._dynamo.exc import BackendCompilerFailed
        errs.append(BackendCompilerFailed)
    except ImportError:
        pass
    try:
        from torch._inductor.exc import InductorError
        errs.append(InductorError)
    except ImportError:
        pass
    return tuple(errs)


def mode() -> str:
    """'auto', 'on', 'jit' or 'off', from MCRENDER_COMPILE (or `pinned`)."""
    if _state.get("pinned"):
        return _state["pinned"]
    v = os.environ.get("MCRENDER_COMPILE", "auto").strip().lower()
    if v in ("", "auto"):
        return "auto"
    if v in _ON:
        return "on"
    if v == "jit":
        return "jit"
    if v in _OFF:
        return "off"
    raise ConfigError(f"MCRENDER_COMPILE must be auto, 1/on, jit or 0/off, got {v!r}")


def decide(n_samples: int, needs_grad: bool, warm: bool = False) -> bool:
    """Whether a render of n_samples camera samples runs its stages compiled (decided once per
    render, before any work). warm: packages of this render's stages are on disk (`is_warm`)."""
    m = mode()
    if needs_grad or m == "off" or _state["unavailable"] is not None:
        return False
    if m == "jit":
        return True
    if m == "auto":
        # loading packages costs milliseconds; building them pays off for large renders on a
        # quiet machine (on a shared one the eager path steps aside instead)
        from .threads import quiet
        if not (warm or (n_samples >= AUTO_MIN_SAMPLES and quiet())):
            return False
    from . import aot
    aot.max_bytes()  # (a render that may build packages refuses a bad MCRENDER_AOT_MAX_MB first)
    aot.variants()   # (and a bad MCRENDER_AOT_VARIANTS)
    return True


def running() -> bool:
    """Whether @fused stages run compiled right now (inside an `active(True)` block, without
    grad): code with a cheaper eager form (data-dependent compaction) and a fusable dense form
    picks between them by this."""
    return _state["active"] and not torch.is_grad_enabled() and not torch.compiler.is_compiling()


def holds_threads() -> bool:
    """Whether a compiled render must keep one thread count: torch.compile's graphs guard on
    it (a change re-traces them); ahead-of-time packages read it at run time."""
    return mode() == "jit" or bool(_failed)


def _render_what(integrator, strict: bool = False) -> str:
    # (strict renders run other stages: the path tracer's vertex as three, see path.VERTEX_STAGE)
    return repr(sorted(integrator.describe().items(), key=lambda kv: kv[0])) + ("|strict" if strict else "")


def is_warm(scene, integrator, strict: bool = False) -> bool:
    """Whether an earlier compiled render of this scene (same content, same code) with this
    integrator (strict or not) ran all its stages from packages, and those packages are still
    on disk."""
    if mode() != "auto":
        return False
    from . import aot
    try:
        marker = aot.render_key(aot.scene_key(scene), _render_what(integrator, strict))
        keys = marker.read_text().split() if marker.exists() else []
    except Exception:  # (a scene the fingerprint cannot walk: no packages for it either)
        return False
    return bool(keys) and all(aot.exists(k) for k in keys)


def note_render(scene, integrator, strict: bool = False) -> None:
    """After a compiled render (strict or not): mark its setting warm when every stage ran from a
    package (the marker lists the packages' keys), and mark those packages used now."""
    if not _state["active"] or _state["aot_calls"] == 0 or _state["calls"] != _state["aot_calls"]:
        return
    from . import aot
    keys = sorted(_state["used"])
    aot.touch(keys)
    try:
        p = aot.render_key(_scene_key(scene), _render_what(integrator, strict))
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(f"{p.name}.{os.getpid()}.tmp")
        tmp.write_text("\n".join(keys) + "\n")
        os.replace(tmp, p)
    except OSError:
        pass


@contextlib.contextmanager
def pinned(m: Optional[str]):
    """Use mode m ('auto', 'on', 'jit', 'off'; None: MCRENDER_COMPILE's) inside the block."""
    prev = _state.get("pinned")
    _state["pinned"] = m
    try:
        yield
    finally:
        _state["pinned"] = prev


@contextlib.contextmanager
def active(on: bool, fixed_scene: bool = False):
    """Run the @fused stages compiled (on) or eager inside the block. fixed_scene: the scene
    does not change inside the block (a render): its package keys are hashed once, not at every
    stage call (research code that changes the scene between calls must leave it False)."""
    prev, keys, took = _state["active"], _state["scene_keys"], _state.get("took_hold", False)
    _state["active"], _state["scene_keys"], _state["took_hold"] = bool(on), ({} if fixed_scene else None), False
    try:
        yield
    finally:
        if _state["took_hold"]:  # (a torch.compile stage held the thread count for this block)
            from . import threads
            threads.hold(False)
        _state["active"], _state["scene_keys"], _state["took_hold"] = prev, keys, took


def _scene_keys(scene) -> tuple[str, str]:
    """(content key, structure key) of the scene, hashed once per `active` block."""
    from . import aot
    cache = _state["scene_keys"]
    if cache is None:  # (the scene may change between calls: hash it each time)
        return aot.scene_keys(scene)
    hit = cache.get(id(scene))
    if hit is None or hit[0] is not scene:
        hit = cache[id(scene)] = (scene, aot.scene_keys(scene))
    return hit[1]


_stage_keys: dict = {}  # (stage, scene key, argument text, device) -> package key (this process)


def _stage_key(fn, scene_key: str, text: str, device) -> str:
    """aot.stage_key, computed once per process for each stage, scene and argument structure
    (it hashes the stage's code and named plugins' files: not work for every bounce)."""
    from . import aot
    # (the variant setting too: a process that changes it between renders gets its packages)
    k = (fn, scene_key, text, str(device), tuple(aot.variants(device)))
    if k not in _stage_keys:
        _stage_keys[k] = aot.stage_key(fn, scene_key, text, device)
    return _stage_keys[k]


def _scene_key(scene) -> str:
    return _scene_keys(scene)[0]


def _package(fn, args, kwargs):
    """The ahead-of-time package of fn for these arguments (loaded or built), with the flat
    argument leaves; (None, None) where the stage cannot be compiled ahead of time.

    A first argument that is not data (tensors, dataclasses and containers of them) is the
    stage's context, the scene: it is baked into the package and its content enters the key."""
    from . import aot
    ctx, rest = (args[0], args[1:]) if args and not aot.is_data(args[0]) else (None, args)
    try:
        text, spec, leaves, batched = aot.args_key((rest, kwargs), _rows(args))
        if not leaves:
            return None, None
        # before the first trace of this stage with these arguments for this context it runs
        # eager once, its result unused: what the stage builds lazily (albedo tables, constants
        # of textured BSDFs) then exists as real tensors before a trace would bake fakes of
        # them. Not where its package is on disk to load (no trace then: the eager call cost a
        # warm process 0.1-0.3 s). Either way the call's result is the package's, so a render
        # has the same bits whether its packages were built or loaded
        first = (fn, text, id(ctx))
        warm_up = first not in _warmed and not aot.exists(_stage_key(fn, _scene_keys(ctx)[0], text,
                                                                       leaves[0].device))
        _warmed.add(first)
    except Exception as exc:  # (arguments or a context the keys cannot take: no package)
        return _no_package(fn, None, exc)
    if warm_up:  # (outside the try: an error of the stage itself is the caller's)
        _state["warm_ups"] += 1
        with _inside():
            fn(*args, **kwargs)
        if _state["scene_keys"] is not None:
            _state["scene_keys"].pop(id(ctx), None)
    try:
        content, structure = _scene_keys(ctx)
    except Exception as exc:
        return _no_package(fn, None, exc)
    key = _stage_key(fn, content, text, leaves[0].device)
    pkg = _packages.get(key)
    if pkg is not None:
        return pkg, leaves
    if key in _failed:
        return None, None
    # a package bakes the scene's tensor values in: where this process built one for the same
    # structure already, the values changed (a parameter sweep); torch.compile takes tensor
    # values as inputs and does not re-trace for them, so it runs the stage instead of a build
    # per value (packages already on disk are still loaded)
    shape_key = _stage_key(fn, structure, text, leaves[0].device)
    if shape_key in _built_shapes and not aot.exists(key):
        _state["swept"] += 1
        return None, None
    t0 = time.perf_counter()
    try:
        if ctx is None:
            def call(_, a, k):
                return fn(*a, **k)
        else:
            def call(c, a, k):
                return fn(c, *a, **k)
        call.__qualname__ = fn.__qualname__  # (the stage's name, for messages)
        with _inside():
            pkg, built = aot.obtain(key, call, ctx, spec, leaves, batched)
        _state["built" if built else "loaded"] += 1
        if built:
            _built_shapes.add(shape_key)
    except Exception as exc:  # export or AOTInductor cannot take this stage: torch.compile will
        return _no_package(fn, key, exc)
    finally:
        _state["compile_s"] += time.perf_counter() - t0
    _packages[key] = pkg
    return pkg, leaves


_inside_depth = threading.local()  # (per thread: another thread's stages run as usual meanwhile)


@contextlib.contextmanager
def _inside():
    """A stage's eager warm-up or its trace for a package: the stages it calls run as its own
    code (a stage made of others, path._vertex, would otherwise build or call their packages;
    torch.export's non-strict trace is not `is_compiling`)."""
    _inside_depth.n = getattr(_inside_depth, "n", 0) + 1
    try:
        yield
    finally:
        _inside_depth.n -= 1


def _no_package(fn, key, exc):
    """Record and report why fn has no package (it runs through torch.compile); (None, None)."""
    reason = f"{fn.__qualname__}: {type(exc).__name__}: {(str(exc).strip().splitlines() or [''])[0][:200]}"
    if key is not None:
        _failed[key] = reason
    _state["fallback"][fn.__qualname__] = reason
    warnings.warn(f"mcrender: no ahead-of-time package for {reason}; this stage runs through "
                  "torch.compile", RuntimeWarning, stacklevel=4)
    return None, None


def _graphs() -> int:
    from torch._dynamo.utils import counters
    return int(counters["stats"]["unique_graphs"])


def _rows(args) -> int:
    """The batch size of a stage call: the length of its first batched argument (a tensor, Rays,
    ShadingPoint ...; the scene and tuples of options do not count)."""
    for a in args:
        if torch.is_tensor(a) and a.ndim > 0:
            return a.shape[0]
        if hasattr(a, "__dataclass_fields__") and hasattr(a, "__len__"):
            return len(a)
    return 1 << 30


def fused(fn=None, *, when=None):
    """Decorator: run fn through torch.compile(dynamic=True) while `active`, else eagerly.
    when: a predicate of the call's arguments; where it is false the call runs eager (a stage
    whose compiled form costs more for some scenes, e.g. `@fused(when=...)` on BSDF-heavy ones).

    The time of calls during which dynamo compiled a new graph is added to `report()`'s
    compile_s (tracing, code generation or cache loading, and that call's own work)."""
    if fn is None:
        return functools.partial(fused, when=when)
    compiled = {}

    @functools.wraps(fn)
    def run(*args, **kwargs):
        if not _state["active"] or getattr(_inside_depth, "n", 0) or torch.is_grad_enabled() \
                or torch.compiler.is_compiling() \
                or _rows(args) < 2 \
                or (when is not None and not when(*args, **kwargs)):
            # (batches of 0 or 1 rows run eager: dynamo specializes those sizes, and a late
            # chunk or the last live path would otherwise compile a graph of its own; a stage
            # called inside another one's trace is part of that one, and is asked nothing
            # before: the len() of a batched dataclass would fix the traced batch size)
            return fn(*args, **kwargs)
        if mode() != "jit":
            pkg, leaves = _package(fn, args, kwargs)
            if pkg is not None:
                _state["calls"] += 1
                _state["aot_calls"] += 1
                _state["used"].add(pkg.key)
                _state["variants"][pkg.key] = pkg.variant
                return pkg(leaves)
        from . import threads
        if not threads._state.get("held"):  # a torch.compile graph guards on the thread count
            threads.hold(True)
            _state["took_hold"] = True
        if "fn" not in compiled:
            # cpp.dynamic_threads: kernels read the thread count at run time (mcrender.threads
            # changes it on a shared machine)
            compiled["fn"] = torch.compile(fn, dynamic=True, options={"cpp.dynamic_threads": True})
        g0, t0 = _graphs(), time.perf_counter()
        try:
            out = compiled["fn"](*args, **kwargs)
        except _compile_errors() as exc:
            reason = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ''}"
            if mode() == "on":
                raise ConfigError(f"MCRENDER_COMPILE=1 but torch.compile cannot compile here ({reason}); "
                                  "install a C++ compiler (CPU) or Triton (GPU), or set MCRENDER_COMPILE=0") from exc
            # auto: say so once, and run eager from now on (the report keeps the reason)
            _state["unavailable"] = reason
            _state["active"] = False
            warnings.warn(f"mcrender: torch.compile is unavailable ({reason}); the shading stages run eager",
                          RuntimeWarning, stacklevel=2)
            return fn(*args, **kwargs)
        _state["calls"] += 1
        if _graphs() != g0:
            _state["graphs"] += _graphs() - g0
            _state["compile_s"] += time.perf_counter() - t0
        return out

    return run


def reset_report() -> None:
    _state.update(compile_s=0.0, graphs=0, calls=0, built=0, loaded=0, aot_calls=0, fallback={}, swept=0,
                  warm_ups=0, used=set(), variants={})


def report() -> dict:
    """What the last renders compiled: mode, whether stages ran compiled, the seconds spent
    building or loading packages and in calls that compiled a torch.compile graph, the
    packages built and loaded, the graphs made, the compiled calls (of them from packages:
    aot_calls), the eager calls before a package was first built (`eager_warm_ups`, see
    _package), how many of the packages run are of each build variant (`aot_variants`, see
    mcrender.aot.VARIANTS) and, where a stage could not be compiled ahead of time, why
    (`aot_fallback`)."""
    out = {"mode": mode(), "active": _state["active"], "compile_s": round(_state["compile_s"], 3),
           "packages_built": _state["built"], "packages_loaded": _state["loaded"],
           "graphs": _state["graphs"], "calls": _state["calls"], "aot_calls": _state["aot_calls"]}
    if _state["fallback"]:
        out["aot_fallback"] = dict(_state["fallback"])  # stage -> why it has no package
    if _state["variants"]:  # how many of the packages run are of each variant (mcrender.aot)
        out["aot_variants"] = dict(sorted(collections.Counter(_state["variants"].values()).items()))
    if _state["warm_ups"]:
        out["eager_warm_ups"] = _state["warm_ups"]
    if _state["swept"]:
        out["aot_swept"] = _state["swept"]  # stage calls of a changed scene run by torch.compile
    if _state["unavailable"] is not None:
        out["unavailable"] = _state["unavailable"]  # why auto fell back to eager
    return out
