"""Python's cyclic garbage collector kept off the objects of the imports (`gc.freeze`).

Why: importing torch and mcrender leaves ~2.5 x 10^5 objects the collector tracks, which live
as long as the process. Each full collection walks all of them: now and then during a render,
and as the interpreter exits, where that took 0.29-0.50 s after a Cornell render (2-core AMD
EPYC; Mitsuba's whole process outside its renders takes ~0.25 s). When `mcrender.render` is
imported, the objects alive then are moved to the collector's permanent generation
(`gc.freeze()`, once per process): collections walk only what was made after, and the exit
takes 0.12-0.15 s.

A full collection runs first (~0.1 s, once), so that only live objects are frozen. The cost: a
reference cycle among the objects alive at that import that later becomes garbage is never
freed (objects without cycles still are, by their reference counts). These are the imports'
module objects, and whatever a program made before importing mcrender.

    MCRENDER_GC_FREEZE=0    leave the collector as it is

`report()` says what was done; `mcrender info` prints it.
"""
from __future__ import annotations

import gc

from .native import switched_off

_state: dict = {}


def freeze_imports() -> str:
    """Freeze the objects alive now (once per process; later calls return the first outcome)."""
    if "report" in _state:
        return _state["report"]
    if switched_off("MCRENDER_GC_FREEZE"):
        why = "as it is (MCRENDER_GC_FREEZE=0)"
    else:
        gc.collect()  # (so that no garbage of the imports is frozen: ~0.1 s, once)
        gc.freeze()
        why = f"the {gc.get_freeze_count()} objects alive at mcrender's import frozen (gc.freeze)"
    _state["report"] = why
    return why


def report() -> str:
    """What `freeze_imports` did in this process (or will do when mcrender.render is imported)."""
    return _state.get("report") or ("as it is (MCRENDER_GC_FREEZE=0)" if switched_off("MCRENDER_GC_FREEZE")
                                    else "objects alive at mcrender.render's import to be frozen (gc.freeze)")
