"""Turning checked descriptions into scene objects; shared by the YAML and Mitsuba XML loaders.

Each builder takes plain Python values plus `where` (file and key path, or file and line) so
that every error names the place at fault.
"""
from __future__ import annotations

from pathlib import Path

import torch

from ..bsdf import Lambertian, Phong, RoughConductor, SmoothConductor, SmoothDielectric, TwoSided
from ..errors import ConfigError, McRenderError
from ..geometry.mesh import load_mesh
from . import shapes as builtin

# Mitsuba's named indices of refraction
IOR = {"vacuum": 1.0, "helium": 1.00004, "hydrogen": 1.00013, "air": 1.000277, "carbon dioxide": 1.00045,
       "water": 1.333, "acetone": 1.36, "ethanol": 1.361, "carbon tetrachloride": 1.461, "glycerol": 1.4729,
       "benzene": 1.501, "silicone oil": 1.52045, "bromine": 1.661, "water ice": 1.31, "fused quartz": 1.458,
       "pyrex": 1.47, "acrylic glass": 1.49, "polypropylene": 1.49, "bk7": 1.5046, "sodium chloride": 1.544,
       "amber": 1.55, "pet": 1.575, "diamond": 2.419}

BSDF_PARAMS = {
    "diffuse": {"reflectance"},
    "phong": {"diffuse_reflectance", "specular_reflectance", "exponent"},
    "roughconductor": {"alpha", "distribution", "material", "eta", "k", "specular_reflectance", "sample_visible"},
    "conductor": {"material", "eta", "k", "specular_reflectance"},
    "dielectric": {"int_ior", "ext_ior", "specular_reflectance", "specular_transmittance"},
    "twosided": {"bsdf"},
}
SHAPES = ("rectangle", "cube", "disk", "sphere", "mesh", "obj", "ply", "stl", "glb")


def ior_value(v, where, key):
    if isinstance(v, str):
        if v.lower() not in IOR:
            raise ConfigError(f"unknown IOR name {v!r}; known: {', '.join(sorted(IOR))}", where, key)
        return IOR[v.lower()]
    return float(v)


def make_bsdf(kind: str, p: dict, where, key=""):
    """kind + params -> BSDF. Unknown kinds/params are errors; ranges are checked by the BSDF."""
    if kind not in BSDF_PARAMS:
        raise ConfigError(f"unknown material type {kind!r}; supported: {', '.join(BSDF_PARAMS)}", where, key)
    unknown = set(p) - BSDF_PARAMS[kind]
    if unknown:
        raise ConfigError(f"material '{kind}' has no parameter(s) {sorted(unknown)}; "
                          f"it takes {sorted(BSDF_PARAMS[kind])}", where, key)
    try:
        if kind == "diffuse":
            return Lambertian(p.get("reflectance", 0.5))
        if kind == "phong":
            return Phong(p.get("diffuse_reflectance", 0.5), p.get("specular_reflectance", 0.2), p.get("exponent", 30.0))
        if kind in ("roughconductor", "conductor"):
            mat = p.get("material", "none")
            if mat != "none" and not ("eta" in p and "k" in p):
                raise ConfigError(f"conductor material preset {mat!r} is not supported (spectral data); "
                                  "give 'eta' and 'k' as RGB values, or material 'none' (F = 1)", where, key)
            eta, k = (p.get("eta"), p.get("k")) if ("eta" in p or "k" in p) else (None, None)
            if (eta is None) != (k is None):
                raise ConfigError("conductor needs both 'eta' and 'k' (or neither, for F = 1)", where, key)
            if kind == "conductor":
                return SmoothConductor(eta, k, p.get("specular_reflectance", 1.0))
            dist = p.get("distribution", "ggx")
            if dist != "ggx":
                raise ConfigError(f"roughconductor distribution {dist!r} is not supported; use 'ggx'", where, key)
            if p.get("sample_visible", True) is not True:
                raise ConfigError("roughconductor: only sample_visible = true is supported", where, key)
            return RoughConductor(p.get("alpha", 0.1), eta, k, p.get("specular_reflectance", 1.0))
        if kind == "dielectric":
            return SmoothDielectric(ior_value(p.get("int_ior", "bk7"), where, key),
                                    ior_value(p.get("ext_ior", "air"), where, key),
                                    p.get("specular_reflectance", 1.0), p.get("specular_transmittance", 1.0))
        if kind == "twosided":
            inner = p.get("bsdf")
            if inner is None:
                raise ConfigError("twosided needs a nested bsdf", where, key)
            return TwoSided(inner)
    except (ConfigError, McRenderError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(str(exc), where, key) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc), where, key) from None


def make_shape_mesh(kind: str, p: dict, base_dir: Path, where, key=""):
    """The mesh of a shape description (before to_world)."""
    if kind == "rectangle":
        m = builtin.rectangle()
    elif kind == "cube":
        m = builtin.cube()
    elif kind == "disk":
        m = builtin.disk(int(p.get("segments", 64)))
    elif kind == "sphere":
        r = float(p.get("radius", 1.0))
        if r <= 0:
            raise ConfigError(f"sphere radius must be > 0, got {r}", where, key)
        m = builtin.sphere(int(p.get("subdivisions", 4)), p.get("center", (0.0, 0.0, 0.0)), r)
    elif kind in ("mesh", "obj", "ply", "stl", "glb"):
        fn = p.get("filename") or p.get("file")
        if fn is None:
            raise ConfigError(f"shape '{kind}' needs a file name", where, key)
        path = (base_dir / fn) if not Path(fn).is_absolute() else Path(fn)
        if not path.is_file():
            raise ConfigError(f"mesh file not found: {path}", where, key)
        try:
            m = load_mesh(path, face_normals=bool(p.get("face_normals", False)))
        except McRenderError as exc:
            raise ConfigError(str(exc), where, key) from None
    else:
        raise ConfigError(f"unknown shape type {kind!r}; supported: {', '.join(SHAPES)}", where, key)
    if p.get("face_normals") and m.normals is not None:
        m.normals = None
    return m


def check_rgb(v, where, key, lo=0.0):
    try:
        t = torch.as_tensor(v, dtype=torch.float32)
    except (TypeError, ValueError):
        raise ConfigError(f"expected a number or an RGB triple, got {v!r}", where, key) from None
    if t.numel() == 1:
        t = t.reshape(1).expand(3).clone()
    if t.shape != (3,):
        raise ConfigError(f"expected a number or 3 values, got {t.numel()}", where, key)
    if not bool(torch.isfinite(t).all()):
        raise ConfigError(f"values must be finite, got {t.tolist()}", where, key)
    if lo is not None and bool((t < lo).any()):
        raise ConfigError(f"values must be >= {lo}, got {t.tolist()}", where, key)
    return t


ORIENTED_IN_MITSUBA = ("rectangle", "disk", "sphere", "cube")


def place_shape(mesh, kind: str, to_world: torch.Tensor):
    """Apply to_world like Mitsuba 3 (checked against it): mesh files (obj, ply, ...) keep their
    winding, so a mirroring transform flips their normals; the built-in rectangle, disk, sphere
    and cube keep their orientation (the normal is transformed as a normal). Our versions of
    those four re-wind their faces under a mirroring transform to match."""
    m = mesh.transformed(to_world.to(mesh.vertices.dtype))
    if kind in ORIENTED_IN_MITSUBA and float(torch.det(to_world[:3, :3].double())) < 0:
        from ..geometry.mesh import Mesh
        m = Mesh(m.vertices, m.faces[:, [0, 2, 1]], m.normals, m.uvs, m.name)
    return m
