"""Fused shading: the per-bounce tensor stages compiled with torch.compile (inductor).

A bounce of the path tracer is three stages between the ray queries (see
mcrender.integrators.path): *arrive* (the surface interaction, the emission found and its MIS
weight, the shading point), *next-event setup* (light sample, f at its direction, MIS weight,
shadow ray) and *continue* (BSDF sample, throughput, roulette probability, next ray). Each is
one Python function over batched tensors; decorated with `@fused`, it runs as one inductor
graph (C++/OpenMP on the CPU, Triton on the GPU) instead of ~50 whole-array eager ops. Random
numbers are drawn outside the stages, so compiled and eager renders take the same decisions
from the same seed.

    MCRENDER_COMPILE=auto   (default) compile renders of at least AUTO_MIN_SAMPLES camera
                            samples that need no gradient, on a quiet machine; others eager
    MCRENDER_COMPILE=1      compile every render without gradients (and the torch BVH)
    MCRENDER_COMPILE=0      never compile (the eager path, always correct and tested)

Shapes are dynamic (`dynamic=True`): one graph serves every chunk size and depth. Inductor's
on-disk cache (TORCHINDUCTOR_CACHE_DIR, default /tmp/torchinductor_<user>) makes a second
process skip code generation; dynamo still re-traces the stages in each new process (that is
the warm-start cost `report()` shows). Renders that need gradients always run eager: the
backward pass is the tested eager one.

    $ MCRENDER_COMPILE=1 python my_study.py          # every render (without gradients) compiled
    >>> res = render(scene, spp=64)
    >>> res.compile      # {'mode': 'on', 'active': True, 'compile_s': 21.3, 'graphs': 3, 'calls': 22}

`render()` decides per render (`decide`); `active(on)` runs the stages of research code that
calls an integrator's Li directly compiled or eager.
"""
from __future__ import annotations

import contextlib
import functools
import os
import time
import warnings

import torch

from .errors import ConfigError

# renders of at least this many camera samples compile under MCRENDER_COMPILE=auto. Measured
# (benchmarks/render_vs_mitsuba.py, 2-core CPU): the Cornell path tracer saves ~1.5 µs per
# sample compiled, and compiling costs ~12 s in a new process with a warm disk cache (dynamo
# re-traces the stages) and ~50 s on a fresh machine: 2^25 samples (e.g. 1024² at 32 spp) pay
# for even the cold compile
AUTO_MIN_SAMPLES = 1 << 25
_ON, _OFF = ("1", "on", "true", "yes"), ("0", "off", "false", "no")
_state = {"active": False, "compile_s": 0.0, "graphs": 0, "calls": 0, "unavailable": None}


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
    """'auto', 'on' or 'off', from MCRENDER_COMPILE."""
    v = os.environ.get("MCRENDER_COMPILE", "auto").strip().lower()
    if v in ("", "auto"):
        return "auto"
    if v in _ON:
        return "on"
    if v in _OFF:
        return "off"
    raise ConfigError(f"MCRENDER_COMPILE must be auto, 1/on or 0/off, got {v!r}")


def decide(n_samples: int, needs_grad: bool) -> bool:
    """Whether a render of n_samples camera samples runs its stages compiled (decided once per
    render, before any work)."""
    m = mode()
    if needs_grad or m == "off" or _state["unavailable"] is not None:
        return False
    if m == "on":
        return True
    # auto: large renders on a quiet machine (a compiled render holds every core, see
    # mcrender.threads.hold; on a shared one the eager path steps aside instead)
    from .threads import quiet
    return n_samples >= AUTO_MIN_SAMPLES and quiet()


@contextlib.contextmanager
def active(on: bool):
    """Run the @fused stages compiled (on) or eager inside the block."""
    prev = _state["active"]
    _state["active"] = bool(on)
    try:
        yield
    finally:
        _state["active"] = prev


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


def fused(fn):
    """Decorator: run fn through torch.compile(dynamic=True) while `active`, else eagerly.

    The time of calls during which dynamo compiled a new graph is added to `report()`'s
    compile_s (tracing, code generation or cache loading, and that call's own work)."""
    compiled = {}

    @functools.wraps(fn)
    def run(*args, **kwargs):
        if not _state["active"] or torch.is_grad_enabled() or _rows(args) < 2:
            # (batches of 0 or 1 rows run eager: dynamo specializes those sizes, and a late
            # chunk or the last live path would otherwise compile a graph of its own)
            return fn(*args, **kwargs)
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
    _state.update(compile_s=0.0, graphs=0, calls=0)


def report() -> dict:
    """What the last renders compiled: mode, whether stages ran compiled, the seconds spent in
    calls that compiled (or loaded) a graph, the graphs made and compiled calls."""
    out = {"mode": mode(), "active": _state["active"], "compile_s": round(_state["compile_s"], 3),
           "graphs": _state["graphs"], "calls": _state["calls"]}
    if _state["unavailable"] is not None:
        out["unavailable"] = _state["unavailable"]  # why auto fell back to eager
    return out
