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

Torch's own import, the largest part (~1 s, ~1.7 x 10^5 objects), runs with the collector
paused when the `mcrender` package is the first to import it (`import_torch`): the three or so
full collections that ran during it (0.16 s measured, each walking everything imported so far)
do not run, and its objects are frozen straight after, without the full collection (0.14 s) that
would find its garbage first. A process that imports mcrender first starts ~0.2 s sooner
(`import mcrender.render`: 0.86-1.40 s, median ~1.0, against 1.05-1.36 s, median ~1.2, six
alternated processes each, 2-core AMD EPYC). The
cost: the ~7000 objects that torch's import leaves in reference cycles, garbage already (0.65 MB
by sys.getsizeof), are frozen with the rest and never freed. What the program made before is
collected first (little: torch is not imported yet); where torch was imported before mcrender,
or the collector is off, torch's import is left as it was.

    MCRENDER_GC_FREEZE=0    leave the collector as it is

`report()` says what was done; `mcrender info` prints it.
"""
from __future__ import annotations

import gc
import sys

from .native import switched_off

_state: dict = {}


def import_torch() -> None:
    """Import torch with the collector paused and freeze its objects (see the module docstring);
    nothing where torch is imported already, the collector is disabled or MCRENDER_GC_FREEZE=0."""
    if "torch" in sys.modules or not gc.isenabled() or switched_off("MCRENDER_GC_FREEZE"):
        return
    gc.collect()  # (the program's garbage from before: torch's objects are not there yet)
    gc.disable()
    try:
        import torch  # noqa: F401
    finally:
        gc.freeze()
        gc.enable()
    _state["torch"] = gc.get_freeze_count()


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
        if "torch" in _state:
            why += f"; torch imported with the collector paused, its {_state['torch']} objects frozen uncollected"
    _state["report"] = why
    return why


def report() -> str:
    """What `freeze_imports` did in this process (or will do when mcrender.render is imported)."""
    return _state.get("report") or ("as it is (MCRENDER_GC_FREEZE=0)" if switched_off("MCRENDER_GC_FREEZE")
                                    else "objects alive at mcrender.render's import to be frozen (gc.freeze)")
