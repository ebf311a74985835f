"""mcrender.collector: the imports' objects frozen off Python's cyclic collector, once."""
from __future__ import annotations

import subprocess
import sys

PROBE = """
import gc, sys, weakref
class Node: pass
gc.disable()  # (so that no collection during the imports frees the early cycle first)
early = Node(); early.me = early; seen_early = weakref.ref(early); del early  # (a cycle from before)
import mcrender.render
gc.enable()
from mcrender import collector
late = Node(); late.me = late; seen_late = weakref.ref(late); del late      # (a cycle from after)
gc.collect()
print(gc.get_freeze_count(), seen_early() is not None, seen_late() is not None, collector.report())
"""


def _probe(code: str, env_value) -> str:
    """The output of a fresh interpreter running code, MCRENDER_GC_FREEZE set to env_value (or unset)."""
    import os
    env = {k: v for k, v in os.environ.items() if k != "MCRENDER_GC_FREEZE"}
    if env_value is not None:
        env["MCRENDER_GC_FREEZE"] = env_value
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def _run(env_value):
    frozen, early, late, report = _probe(PROBE, env_value).strip().split(" ", 3)
    return int(frozen), early == "True", late == "True", report


def test_importing_the_renderer_freezes_the_objects_alive_then():
    """The objects alive when mcrender.render is imported (torch's among them: ~10^5 or more)
    leave the collector's view after a full collection: a cycle that was garbage before the
    import is freed then, not frozen, and one made after is collected as usual; `report` says
    how many were frozen."""
    frozen, early, late, report = _run(None)
    assert frozen > 50_000 and not early and not late
    # (the count then: objects of it freed by their reference counts since leave the generation)
    assert report.startswith("the ") and int(report.split()[1]) >= frozen and "gc.freeze" in report


def test_the_switch_leaves_the_collector_as_it_is():
    frozen, early, late, report = _run("0")
    assert frozen == 0 and not early and not late and "MCRENDER_GC_FREEZE=0" in report


PROBE_TORCH = """
import gc, sys, weakref
class Node: pass
early = Node(); early.me = early; seen_early = weakref.ref(early); del early  # (a cycle from before)
full = []
gc.callbacks.append(lambda phase, info: full.append(1) if phase == "start" and info["generation"] == 2 else None)
import mcrender
print(len(full), "torch" in sys.modules, gc.get_freeze_count(), seen_early() is not None, gc.isenabled())
import mcrender.render
print(len(full))
"""


def _run_torch(env_value):
    full, torch_in, frozen, early, enabled, full_render = _probe(PROBE_TORCH, env_value).split()
    return int(full), torch_in == "True", int(frozen), early == "True", enabled == "True", int(full_render)


def test_torch_is_imported_without_full_collections():
    """`import mcrender` imports torch with the collector paused: one full collection (of what the
    program made before: the early cycle is freed, not frozen), none during torch's import, its
    objects frozen straight after, the collector enabled again; importing the renderer then adds
    one (freeze_imports'). Off with MCRENDER_GC_FREEZE=0: torch is imported by the renderer's
    modules, and its import runs full collections of its own."""
    full, torch_in, frozen, early, enabled, full_render = _run_torch(None)
    assert torch_in and full == 1 and frozen > 50_000 and not early and enabled and full_render == 2
    full, torch_in, frozen, early, enabled, full_render = _run_torch("0")
    assert not torch_in and full == 0 and frozen == 0 and enabled and full_render >= 1
