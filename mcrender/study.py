"""Variance studies from configs: estimators x (spp ladder | equal time budgets) x seeds,
measured against a cached high-sample reference.

Config (YAML):
    name: cornell_estimators
    scene: ../scenes/cornell_box.yaml        # relative to the config file
    resolution: [64, 64]                     # optional override
    reference: {spp: 4096, integrator: {...}, chunk_size: 65536}
    seeds: 3                                 # independent seeds per point
    spp: [1, 4, 16]                          # an spp ladder ...
    time_budget: [0.5, 2.0]                  # ... or equal-time budgets in seconds
    metrics: [mse, relmse, psnr, ssim]
    regions: {name: [y0, y1, x0, x1]}        # optional: MSE per image region
    plugins: [my_plugins.py]                 # optional: files registering plugins (relative)
    sampler: independent                     # optional default: independent | stratified | sobol
    targets: [1e-2, 1e-3]                    # optional relMSE targets of the time-to-error table
    settings:
      - {label: uniform, integrator: {type: path, max_depth: 8, estimator: uniform}}
      - {label: sobol, sampler: sobol, integrator: {type: path, estimator: mis_power}}
      - {label: mine, integrator: {type: direct, estimator: {preset: mis, heuristic: my_mod:my_w}}}
    out: outputs/studies/cornell_estimators  # relative to the repository root / cwd

A heuristic or estimator written `module:name` is that object of a user's Python module (the
file module.py next to the config, or an importable module), registered under that name.

Per row (setting and point, over seeds): each metric's mean, std and 95% confidence half-width
(`_ci95`, Student t); `mse_corrected` / `relmse_corrected`: the metric minus what the
reference's own noise adds (see metrics.reference_noise); efficiency 1 / (MSE · time) with
`efficiency_ci95` (delta method). Per setting: the fitted convergence rate (slope of log MSE and
log relMSE, reference noise removed, against log spp, with its standard error) and the time
needed to reach each relMSE target (reference noise removed).

Outputs: results.csv and results.json (rows, fits, time to error), error_vs_time.png (log-log),
error_vs_spp.png (with 95% intervals), efficiency.png, grid.png (renders and per-pixel error
maps), and summary tables on stdout.
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import os
from pathlib import Path
from typing import List, Optional

import torch

from . import fused
from . import metrics as M
from .distributed import all_gather, barrier, world
from .errors import ConfigError, McRenderError, read_yaml
from .integrators import make_integrator
from .reference import render_reference
from .registry import load_plugins
from .render import render
from .samplers import sampler_spec
from .scene import load_scene

STUDY_KEYS = {"name", "scene", "resolution", "reference", "seeds", "spp", "time_budget", "metrics",
              "regions", "settings", "out", "description", "chunk_size", "plugins", "sampler", "targets"}
SETTING_KEYS = {"label", "integrator", "sampler"}


def load_config(path) -> dict:
    path = Path(path)
    cfg = read_yaml(path, "study config")
    if not isinstance(cfg, dict):
        raise ConfigError("a study config is a mapping", path)
    unknown = set(cfg) - STUDY_KEYS
    if unknown:
        raise ConfigError(f"unknown key(s) {sorted(unknown)}; allowed: {sorted(STUDY_KEYS)}", path)
    plugins = cfg.get("plugins", [])
    if not isinstance(plugins, list) or not all(isinstance(x, str) for x in plugins):
        raise ConfigError(f"expected a list of file names, got {plugins!r}", path, "plugins")
    load_plugins(plugins, path.parent, path)  # before anything names a plugin
    for req in ("scene", "settings"):
        if req not in cfg:
            raise ConfigError(f"'{req}' is required", path, req)
    if ("spp" in cfg) == ("time_budget" in cfg):
        raise ConfigError("give exactly one of 'spp' (a ladder) or 'time_budget' (seconds)", path)
    _check_values(cfg, path)
    if not isinstance(cfg["settings"], list) or not cfg["settings"]:
        raise ConfigError("expected a non-empty list of settings", path, "settings")
    if "sampler" in cfg:
        sampler_spec(cfg["sampler"], path, "sampler")
    targets = cfg.get("targets", [])
    if not isinstance(targets, list) or not all(isinstance(t, (int, float)) and t > 0 for t in targets):
        raise ConfigError(f"expected a list of positive relMSE values, got {targets!r}", path, "targets")
    for i, s in enumerate(cfg["settings"]):
        if not isinstance(s, dict) or "label" not in s or "integrator" not in s:
            raise ConfigError("each setting needs 'label' and 'integrator'", path, f"settings[{i}]")
        unknown = set(s) - SETTING_KEYS
        if unknown:
            raise ConfigError(f"unknown key(s) {sorted(unknown)}; allowed: {sorted(SETTING_KEYS)}", path,
                              f"settings[{i}]")
        if not isinstance(s["integrator"], (dict, str)):
            raise ConfigError("an integrator is a name or a mapping", path, f"settings[{i}].integrator")
        if "sampler" in s:
            sampler_spec(s["sampler"], path, f"settings[{i}].sampler")
        try:
            resolve_user_objects(s["integrator"], path.parent)
            make_integrator(s["integrator"] if isinstance(s["integrator"], str) else dict(s["integrator"]))
        except ConfigError as exc:
            raise ConfigError(str(exc), path, f"settings[{i}].integrator") from None
    for m in cfg.get("metrics", ["mse", "relmse", "psnr", "ssim"]):
        if m not in M.METRICS:
            raise ConfigError(f"unknown metric {m!r}; choose from {M.METRICS}", path, "metrics")
    cfg["_path"] = path
    return cfg


def _user_object(ref: str, base_dir: Path, kind: str):
    """The object `name` of module `module` for a 'module:name' reference: the file
    module.py in base_dir if there is one, else an importable module."""
    import importlib
    import importlib.util
    mod_name, _, attr = ref.partition(":")
    if not mod_name or not attr:
        raise ConfigError(f"{kind} {ref!r}: expected 'module:name'")
    f = base_dir / (mod_name.replace(".", "/") + ".py")
    try:
        if f.is_file():
            spec = importlib.util.spec_from_file_location(f"mcrender_user.{mod_name}", f)
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
        else:
            mod = importlib.import_module(mod_name)
    except ImportError as exc:
        raise ConfigError(f"{kind} {ref!r}: no file {f} and no importable module {mod_name!r} ({exc})") from None
    if not hasattr(mod, attr):
        raise ConfigError(f"{kind} {ref!r}: module {mod_name!r} has no {attr!r}")
    return getattr(mod, attr)


def _user_refs(integrator) -> list:
    """[(kind, 'module:name')] an integrator spec names: its estimator, or its heuristic."""
    est = integrator.get("estimator") if isinstance(integrator, dict) else None
    refs = [("estimator", est)] if isinstance(est, str) else \
        [("heuristic", est.get("heuristic"))] if isinstance(est, dict) else []
    return [(k, r) for k, r in refs if isinstance(r, str) and ":" in r]


def resolve_user_objects(integrator, base_dir: Path) -> None:
    """Register the 'module:name' heuristics and estimator presets an integrator spec names
    (under that name), so that the registries resolve them like built-ins."""
    from .estimators.config import EstimatorConfig
    from .registry import HEURISTICS, PRESETS
    for kind, ref in _user_refs(integrator):
        if ref in (PRESETS if kind == "estimator" else HEURISTICS):
            continue
        obj = _user_object(ref, base_dir, kind)
        if kind == "estimator":
            obj = EstimatorConfig(**obj) if isinstance(obj, dict) else obj
            if not isinstance(obj, EstimatorConfig):
                raise ConfigError(f"estimator {ref!r} is a {type(obj).__name__}, not an EstimatorConfig or mapping")
            PRESETS.register(obj, name=ref)
        else:
            if not callable(obj):
                raise ConfigError(f"heuristic {ref!r} is not a function")
            HEURISTICS.register(obj, name=ref)


def _check_values(cfg, path):
    def ints(key, v, n=None):
        ok = isinstance(v, list) and v and all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in v)
        if not ok or (n is not None and len(v) != n):
            raise ConfigError(f"expected a list of {n or 'one or more'} whole numbers >= 1, got {v!r}", path, key)
    if "spp" in cfg:
        ints("spp", cfg["spp"])
    if "time_budget" in cfg:
        tb = cfg["time_budget"]
        if not isinstance(tb, list) or not tb or not all(isinstance(x, (int, float)) and x > 0 for x in tb):
            raise ConfigError(f"expected a list of positive seconds, got {tb!r}", path, "time_budget")
    if "seeds" in cfg:
        ints("seeds", [cfg["seeds"]] if isinstance(cfg["seeds"], int) else cfg["seeds"], 1)
    if "resolution" in cfg:
        ints("resolution", cfg["resolution"], 2)
    if "chunk_size" in cfg:
        ints("chunk_size", [cfg["chunk_size"]], 1)
    ref = cfg.get("reference", {})
    if not isinstance(ref, dict):
        raise ConfigError(f"expected a mapping, got {ref!r}", path, "reference")
    unknown = set(ref) - {"spp", "integrator", "seed", "chunk_size", "cache_dir"}
    if unknown:
        raise ConfigError(f"unknown key(s) {sorted(unknown)}", path, "reference")
    for k in ("spp", "chunk_size"):
        if k in ref:
            ints(f"reference.{k}", [ref[k]], 1)
    if "seed" in ref and (isinstance(ref["seed"], bool) or not isinstance(ref["seed"], int)):
        raise ConfigError(f"expected a whole number, got {ref['seed']!r}", path, "reference.seed")


def resolve_path(cfg, key: str) -> Path:
    """A path of the config: relative to the config file, else (a copied config) to the
    current folder; an error names both places tried."""
    raw = Path(cfg[key])
    if raw.is_absolute():
        candidates = [raw]
    else:
        candidates = [cfg["_path"].parent / raw, Path.cwd() / raw]
    for c in candidates:
        if c.is_file():
            return c.resolve()
    raise ConfigError(f"file not found; tried {', '.join(str(c) for c in candidates)}", cfg["_path"], key)


def apply_overrides(cfg: dict, overrides: dict) -> dict:
    """Command-line overrides: spp (list), time_budget (list), seeds, resolution, reference_spp."""
    cfg = dict(cfg)
    if "spp" in overrides:
        cfg.pop("time_budget", None)
        cfg["spp"] = list(overrides["spp"])
    if "time_budget" in overrides:
        cfg.pop("spp", None)
        cfg["time_budget"] = list(overrides["time_budget"])
    for k in ("seeds", "resolution"):
        if k in overrides:
            cfg[k] = overrides[k]
    if "reference_spp" in overrides:
        cfg["reference"] = {**dict(cfg.get("reference", {})), "spp": overrides["reference_spp"]}
    return cfg


def _scene(cfg):
    scene_path = resolve_path(cfg, "scene")
    scene = load_scene(scene_path)
    if "resolution" in cfg:
        scene.camera.set_resolution(*(int(v) for v in cfg["resolution"]))
    return scene, scene_path


def _render_timed(scene, integ, spp, seed, chunk, sampler=None):
    # a study compares run times: under MCRENDER_COMPILE=auto some of its renders would run
    # compiled (packages on disk, large renders) and others eager, so they all run eager unless
    # MCRENDER_COMPILE says otherwise
    with fused.pinned("off") if fused.mode() == "auto" else contextlib.nullcontext():
        res = render(scene, integ, spp=spp, seed=seed, chunk_size=chunk, sampler=sampler, moments=False)
    return res, (sum(res.rays_per_depth) if res.rays_per_depth else None)


TONEMAP_NOTE = ("psnr and ssim are computed on sRGB-encoded images clipped to [0, 1] (display values); "
                "mse and relmse on linear radiance")


def _cells(cfg) -> list:
    """The study's units of work, in table order: (setting index, points). With an spp ladder a
    cell is one setting at one spp (all seeds); with time budgets one setting (its calibration
    and every budget). `cost` orders them longest first."""
    seeds = int(cfg.get("seeds", 3))
    if "spp" in cfg:
        return [{"setting": i, "spp": int(v), "cost": int(v) * seeds}
                for i in range(len(cfg["settings"])) for v in cfg["spp"]]
    return [{"setting": i, "budgets": [float(t) for t in cfg["time_budget"]],
             "cost": sum(cfg["time_budget"]) * seeds} for i in range(len(cfg["settings"]))]


def _user_files(integrator, base_dir: Path) -> list:
    """Hashes of the user files a setting's `module:name` objects come from (cache keys)."""
    out = []
    for _, r in _user_refs(integrator):
        f = base_dir / (r.partition(":")[0].replace(".", "/") + ".py")
        out.append(hashlib.sha256(f.read_bytes()).hexdigest()[:16] if f.is_file() else r)
    return out


def _cell_key(cfg, cell, ref_meta, scene_sampler=None) -> str:
    s = cfg["settings"][cell["setting"]]
    spec = {"setting": s, "cell": {k: v for k, v in cell.items() if k != "cost"},
            "sampler": sampler_spec(s.get("sampler", cfg.get("sampler")) or scene_sampler),
            "user_files": _user_files(s["integrator"], cfg["_path"].parent),
            "seeds": cfg.get("seeds", 3), "resolution": cfg.get("resolution"), "metrics": cfg.get("metrics"),
            "regions": cfg.get("regions"), "chunk": cfg.get("chunk_size"), "reference": ref_meta.get("key")}
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _cell_name(cfg, cell) -> str:
    label = cfg["settings"][cell["setting"]]["label"]
    return f"{label} spp {cell['spp']}" if "spp" in cell else f"{label} (time budgets {cell['budgets']})"


def run_study(cfg_or_path, out: Optional[Path] = None, log=print, overrides: Optional[dict] = None) -> List[dict]:
    """Run a study; returns its rows (on rank 0 of a torchrun job; the other ranks return []).

    Under torchrun the reference's chunks and then the cells are spread over the ranks (cells
    longest first). Each finished cell is kept under <out>/cells/ until the study completes, so
    when a cell fails (reported with its rank) the others are kept and a re-run does only what is
    missing."""
    cfg = load_config(cfg_or_path) if not isinstance(cfg_or_path, dict) else cfg_or_path
    cfg = apply_overrides(cfg, overrides or {})
    for s in cfg["settings"]:  # (a config given as a dict did not pass load_config)
        resolve_user_objects(s["integrator"], cfg["_path"].parent)
    resolve_user_objects(dict(cfg.get("reference", {})).get("integrator"), cfg["_path"].parent)
    scene, scene_path = _scene(cfg)
    wd = world(scene.device)
    say = log if wd.main else (lambda *a: None)
    name = cfg.get("name", cfg["_path"].stem)
    out = Path(out or cfg.get("out", f"outputs/studies/{name}"))
    out.mkdir(parents=True, exist_ok=True)
    chunk = int(cfg.get("chunk_size", 1 << 16))
    rcfg = dict(cfg.get("reference", {}))
    ref, ref_var, ref_meta = render_reference(scene, scene_path, int(rcfg.get("spp", 1024)),
                                              rcfg.get("integrator"), int(rcfg.get("seed", 0)),
                                              int(rcfg.get("chunk_size", chunk)),
                                              rcfg.get("cache_dir", "outputs/references"), progress=None,
                                              log=say)
    metric_names = cfg.get("metrics", ["mse", "relmse", "psnr", "ssim"])
    cells = _cells(cfg)
    cell_dir = out / "cells"
    cell_dir.mkdir(exist_ok=True)
    for c in cells:
        c["file"] = cell_dir / f"{_cell_key(cfg, c, ref_meta, scene.sampler)}.pt"
    todo = sorted((c for c in cells if not c["file"].is_file()), key=lambda c: -c["cost"])
    todo = all_gather(wd, [c["file"].name for c in todo])[0]  # rank 0's list, before anyone works
    by_file = {c["file"].name: c for c in cells}
    for fname in wd.share(todo):
        c = by_file[fname]
        err = c["file"].with_suffix(".err.json")
        try:
            rows, images = _run_cell(cfg, c, scene, ref, metric_names, chunk, log, M.reference_noise(ref, ref_var))
        except Exception as exc:  # keep going: the other cells' results are kept
            err.write_text(json.dumps({"rank": wd.rank, "cell": _cell_name(cfg, c),
                                       "error": f"{type(exc).__name__}: {exc}"}))
            log(f"  rank {wd.rank} failed on cell {_cell_name(cfg, c)}: {type(exc).__name__}: {exc}")
            continue
        err.unlink(missing_ok=True)
        tmp = c["file"].with_suffix(".tmp")
        torch.save({"rows": rows, "images": images}, tmp)
        os.replace(tmp, c["file"])
    barrier(wd)
    if not wd.main:
        barrier(wd)
        return []
    rows, images, failed = [], {}, []
    for c in cells:
        if c["file"].is_file():
            r = torch.load(c["file"])
            rows += r["rows"]
            images.update(r["images"])
        else:
            e = c["file"].with_suffix(".err.json")
            failed.append(json.loads(e.read_text()) if e.is_file() else {"rank": "?", "cell": _cell_name(cfg, c),
                                                                         "error": "not run"})
    fits = convergence(rows, metric_names)
    tte = time_to_error_table(rows, cfg.get("targets") or default_targets(rows))
    _write(rows, out, name, ref_meta, fits, tte)
    if failed:
        barrier(wd)
        msg = "; ".join(f"rank {f['rank']} failed on cell {f['cell']}: {f['error']}" for f in failed)
        raise McRenderError(f"{len(failed)} of {len(cells)} study cells failed ({msg}); the {len(cells) - len(failed)} "
                            f"finished ones are kept in {cell_dir} and in results.csv: re-run to do only the rest")
    _plots(rows, images, ref, out, metric_names)
    summary(rows, metric_names, log)
    print_fits(fits, tte, log)
    if any(m in metric_names for m in ("psnr", "ssim")):
        log(f"({TONEMAP_NOTE})")
    regions = cfg.get("regions", {})
    if regions:
        log("\nMSE per region")
        summary(rows, [f"mse[{r}]" for r in regions], log, extra=())
    for c in cells:  # complete: the per-cell cache has served its purpose
        c["file"].unlink(missing_ok=True)
    log(f"\nwrote {out}/results.csv, results.json, error_vs_time.png, error_vs_spp.png, efficiency.png, grid.png")
    barrier(wd)
    return rows


def _run_cell(cfg, cell, scene, ref, metric_names, chunk, log, ref_noise):
    """The rows and the seed-0 images of one cell."""
    s = cfg["settings"][cell["setting"]]
    label = s["label"]
    integ = make_integrator(s["integrator"] if isinstance(s["integrator"], str) else dict(s["integrator"]))
    smp = s.get("sampler", cfg.get("sampler"))
    seeds = int(cfg.get("seeds", 3))
    regions = cfg.get("regions", {})
    if "spp" in cell:
        points = [("spp", cell["spp"])]
    else:  # equal time: fit seconds = a + b spp on two calibration runs, solve for spp
        _render_timed(scene, integ, 1, 997, chunk, smp)  # warm-up
        r1, _ = _render_timed(scene, integ, 2, 998, chunk, smp)
        r2, _ = _render_timed(scene, integ, 8, 999, chunk, smp)
        b = max((r2.seconds - r1.seconds) / 6, 1e-6)
        a = max(r1.seconds - 2 * b, 0.0)
        points = [("time", t, max(1, int(round((t - a) / b)))) for t in cell["budgets"]]
    rows, images = [], {}
    for pt in points:
        spp = pt[1] if pt[0] == "spp" else pt[2]
        per_seed, depth_rays, discarded, disturbed, compiling = [], [], {}, 0, 0
        for seed in range(seeds):
            res, rays = _render_timed(scene, integ, spp, seed, chunk, smp)
            th = res.threads or {}
            if th.get("changes") or (th.get("min") or 0) < (th.get("cores") or 0):
                disturbed += 1  # other processes took cores during this render (mcrender.threads)
            c = res.compile or {}
            if c.get("graphs") or c.get("packages_built"):
                compiling += 1  # this render compiled fused stages: its time includes that
            m = M.compute(res.image, ref, metric_names)
            for rn, (y0, y1, x0, x1) in regions.items():
                m[f"mse[{rn}]"] = float(M.mse(res.image[y0:y1, x0:x1], ref[y0:y1, x0:x1]))
            m["seconds"] = res.seconds
            m["invalid"] = float(res.invalid)  # dropped pixel samples (mean over seeds below)
            for cause, k in res.discarded.items():
                discarded[cause] = discarded.get(cause, 0) + k
            m["rays_per_sample"] = (rays / res.samples) if rays else float("nan")
            if seed == 0 and res.rays_per_depth:
                depth_rays = [r / res.samples for r in res.rays_per_depth]
            per_seed.append(m)
            if seed == 0:
                images[(label, spp)] = res.image
        row = {"label": label, "spp": spp, "budget": pt[1] if pt[0] == "time" else None, "seeds": seeds,
               "sampler": sampler_spec(smp if smp is not None else scene.sampler)["type"]}
        row["rays_per_depth"] = " ".join(f"{r:.3g}" for r in depth_rays)
        row["timing_disturbed"] = disturbed  # seeds whose render shared the CPU with other work
        row["timing_compiled"] = compiling  # seeds whose render time includes compiling (mcrender.fused)
        if compiling:
            log(f"warning: {label} at {spp} spp: {compiling} of {seeds} renders include compiling their shading "
                "stages (MCRENDER_COMPILE): their times are not comparable; set MCRENDER_COMPILE=0 or 1 and "
                "warm up first")
        if disturbed:
            log(f"warning: {label} at {spp} spp: {disturbed} of {seeds} renders shared the CPU with other "
                "processes (threads were reduced): their times, and the efficiency, are not comparable")
        # values discarded by cause@depth, summed over seeds ("" when none)
        row["discarded"] = " ".join(f"{k}={v}" for k, v in sorted(discarded.items()))
        for k in per_seed[0]:
            v = torch.tensor([p[k] for p in per_seed], dtype=torch.float64)
            row[k] = float(v.mean())
            row[f"{k}_std"] = float(v.std()) if seeds > 1 else 0.0
            if k in M.METRICS:
                row[f"{k}_ci95"] = M.ci95(row[f"{k}_std"], seeds)
        for k in ("mse", "relmse"):
            if k in row:  # what the reference's own noise adds, taken out
                row[f"{k}_corrected"] = row[k] - ref_noise[k]
        row["efficiency"] = M.efficiency(row["mse"], row["seconds"]) if "mse" in row else float("nan")
        if "mse" in row and seeds > 1 and row["mse"] > 0:  # delta method: relative errors add
            rel = ((row["mse_std"] / row["mse"]) ** 2 + (row["seconds_std"] / row["seconds"]) ** 2) ** 0.5
            row["efficiency_ci95"] = M.ci95(row["efficiency"] * rel, seeds)
        rows.append(row)
        log(f"  {label:24s} spp {spp:6d}  time {row['seconds']:7.3f} s  " +
            "  ".join(f"{k} {row[k]:.4g}" for k in metric_names))
    return rows, images


def convergence(rows, metric_names) -> dict:
    """{label: {metric: fit_rate(...)}} over each setting's spp ladder (needs >= 2 spp values),
    of the reference-corrected MSE and relMSE (points where the correction leaves nothing
    positive, i.e. at the reference's own noise level, are left out)."""
    fits = {}
    for lab in dict.fromkeys(r["label"] for r in rows):
        rs = sorted((r for r in rows if r["label"] == lab and r.get("budget") is None), key=lambda r: r["spp"])
        if len({r["spp"] for r in rs}) < 2:
            continue
        fits[lab] = {}
        for m in ("mse", "relmse"):
            if m not in metric_names:
                continue
            pts = [r for r in rs if r.get(f"{m}_corrected", r[m]) > 0]
            fits[lab][m] = M.fit_rate([r["spp"] for r in pts], [r.get(f"{m}_corrected", r[m]) for r in pts],
                                      [r[f"{m}_std"] for r in pts], rs[0]["seeds"])
    return fits


def default_targets(rows) -> list:
    """Powers of ten inside the range of relMSE the study measured (at most three)."""
    import math
    v = [r["relmse"] for r in rows if r.get("relmse", 0) > 0]
    if not v:
        return []
    lo, hi = math.ceil(math.log10(min(v))), math.floor(math.log10(max(v)))
    return [10.0 ** k for k in range(hi, lo - 1, -1)][:3]


def time_to_error_table(rows, targets) -> dict:
    """{label: {target: seconds or None}}: the time each setting needs to reach each relMSE
    (reference-corrected)."""
    out = {}
    for lab in dict.fromkeys(r["label"] for r in rows):
        rs = [r for r in rows if r["label"] == lab and r.get("relmse_corrected", r.get("relmse", 0)) > 0]
        out[lab] = {str(t): M.time_to_error([r["seconds"] for r in rs],
                                            [r.get("relmse_corrected", r["relmse"]) for r in rs], float(t))
                    for t in targets}
    return out


def print_fits(fits, tte, log=print) -> None:
    if fits:
        log("\nconvergence rate: slope of log error (reference noise removed) against log spp (± standard "
            "error; -1 for independent Monte Carlo)")
        for lab, f in fits.items():
            log(f"  {lab:24s} " + "  ".join(f"{m} {v['slope']:+.3f} ± {v['slope_se']:.3f}" for m, v in f.items()))
    targets = next(iter(tte.values()), {}) if tte else {}
    if targets:
        log("\ntime to reach relMSE (s; '-' outside the measured range: not extrapolated)")
        log("  " + " " * 24 + "".join(f"{float(t):>12.3g}" for t in targets))
        for lab, row in tte.items():
            log(f"  {lab:24s}" + "".join(f"{v:12.4g}" if v is not None else f"{'-':>12s}" for v in row.values()))


def _write(rows, out, name, ref_meta, fits=None, tte=None):
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    (out / "results.json").write_text(json.dumps({"study": name, "reference": ref_meta, "metrics_note": TONEMAP_NOTE,
                                                  "rows": rows, "convergence": fits or {},
                                                  "time_to_relmse": tte or {}}, indent=2))


def summary(rows, metric_names, log=print, extra=("mse_corrected", "efficiency", "rays_per_sample")):
    cols = ["label", "spp", "seconds"] + [m for m in metric_names] + list(extra)
    log("\n" + "  ".join(f"{c:>12s}" if c != "label" else f"{c:24s}" for c in cols))
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c)
            if c == "label":
                cells.append(f"{v:24s}")
            elif isinstance(v, float):
                cells.append(f"{v:12.4g}")
            else:
                cells.append(f"{v!s:>12s}")
        log("  ".join(cells))


def _plots(rows, images, ref, out, metric_names):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    labels = list(dict.fromkeys(r["label"] for r in rows))
    for xkey, fname in (("seconds", "error_vs_time.png"), ("spp", "error_vs_spp.png")):
        fig, ax = plt.subplots(1, 2, figsize=(11, 4))
        for lab in labels:
            rs = [r for r in rows if r["label"] == lab]
            for a, m in zip(ax, ("mse", "relmse")):
                if m in rs[0]:
                    err = [r.get(f"{m}_ci95", r[f"{m}_std"]) for r in rs]  # 95% interval over seeds
                    err = [0.0 if e != e else e for e in err]
                    a.errorbar([r[xkey] for r in rs], [r[m] for r in rs], yerr=err, marker="o", label=lab, capsize=2)
        for a, m in zip(ax, ("MSE", "relMSE")):
            a.set(xscale="log", yscale="log", xlabel="time [s]" if xkey == "seconds" else "spp", ylabel=m)
            a.grid(True, which="both", alpha=0.3)
        ax[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(max(5, len(labels) * 1.1), 3.8))
    best = {lab: max(r["efficiency"] for r in rows if r["label"] == lab) for lab in labels}
    ax.bar(range(len(labels)), [best[l] for l in labels])
    ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize=8)
    ax.set(yscale="log", ylabel="efficiency 1/(MSE·time)")
    fig.tight_layout()
    fig.savefig(out / "efficiency.png", dpi=110)
    plt.close(fig)
    # grid: reference, then each setting at its largest spp, with |error| maps
    top = {lab: max((k for k in images if k[0] == lab), key=lambda k: k[1]) for lab in labels}
    from .io.png import tonemap
    n = len(labels) + 1
    fig, ax = plt.subplots(2, n, figsize=(2.2 * n, 4.6))
    ax = ax.reshape(2, n)
    ax[0, 0].imshow(tonemap(ref).numpy())
    ax[0, 0].set_title("reference", fontsize=8)
    err_max = max(float((images[top[l]] - ref).abs().mean(-1).quantile(0.99)) for l in labels) or 1.0
    ax[1, 0].text(0.5, 0.5, f"|error|\n0 .. {err_max:.3g}", ha="center", va="center", fontsize=8)
    ax[1, 0].set_frame_on(False)
    for j, lab in enumerate(labels, 1):
        img = images[top[lab]]
        ax[0, j].imshow(tonemap(img).numpy())
        ax[0, j].set_title(f"{lab}\n{top[lab][1]} spp", fontsize=7)
        ax[1, j].imshow((img - ref).abs().mean(-1).numpy(), cmap="inferno", vmin=0, vmax=err_max)
    for a in ax.reshape(-1):
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    fig.savefig(out / "grid.png", dpi=110)
    plt.close(fig)
