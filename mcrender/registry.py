"""Plugin registries: the single source of truth for what a name in a scene, a study or on the
command line means.

One `Registry` per plugin kind (BSDFs, emitters, shapes, integrators, estimator presets, MIS
heuristics). A plugin class carries its `name` and its parameter table `parameters` (a tuple of
`Param`: type, default, range, documentation) and builds itself from a checked mapping with
`from_params`. The YAML and Mitsuba XML loaders, the CLI's choices and help, `mcrender plugins`
and the contract tests all read these tables, so a plugin registered from research code is usable
everywhere at once:

    >>> from mcrender.registry import BSDFS, Param
    >>> @BSDFS.register
    ... class Velvet(BSDF):
    ...     name = "velvet"
    ...     parameters = (Param("reflectance", "rgb", 0.5, lo=0, hi=1, texture=True),)
    ...     ...
"""
from __future__ import annotations

import importlib.util
import inspect
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, Optional

import torch

from .errors import (
    ConfigError,
    McRenderError,
    ParameterError,
    PluginError,
    UnknownParameterError,
)

REQUIRED = object()  # default of a parameter that must be given
PARAM_TYPES = ("rgb", "float", "int", "bool", "str", "point", "ior", "bsdf", "any")


@dataclass(frozen=True)
class Param:
    """One entry of a plugin's parameter table.

    type: 'rgb' (a number or 3 numbers), 'float', 'int', 'bool', 'str', 'point' (3 numbers),
    'ior' (a number or a named index of refraction), 'bsdf' (a nested material), 'any';
    lo / hi: inclusive range of every component; choices: allowed values; differentiable: the
    value is a tensor that `params()` exposes to gradients.
    """

    name: str
    type: str
    default: Any = REQUIRED
    lo: Optional[float] = None
    hi: Optional[float] = None
    choices: Optional[tuple] = None
    doc: str = ""
    differentiable: bool = False
    texture: bool = False  # may be a texture (mcrender.textures), evaluated per shading point

    def __post_init__(self):
        if self.type not in PARAM_TYPES:
            raise PluginError(f"parameter {self.name!r}: unknown type {self.type!r}")

    @property
    def required(self) -> bool:
        return self.default is REQUIRED

    def describe(self) -> str:
        rng = ""
        if self.lo is not None or self.hi is not None:
            rng = f" in [{'-inf' if self.lo is None else self.lo}, {'inf' if self.hi is None else self.hi}]"
        ch = f" one of {list(self.choices)}" if self.choices else ""
        d = "required" if self.required else f"default {self.default!r}"
        tx = "; or a texture" if self.texture else ""
        return f"{self.name} ({self.type}{rng}{ch}; {d}{tx}){': ' + self.doc if self.doc else ''}"

    def check(self, value, owner: str):
        """Validate a plain value (from a file or the command line); tensors are checked by
        `tensor()`. Raises ParameterError naming the owner and the parameter."""
        where = f"{owner}: '{self.name}'"
        if self.type == "bool" and not isinstance(value, bool):
            raise ParameterError(f"{where} must be true or false, got {value!r}")
        if self.type == "int" and (isinstance(value, bool) or not isinstance(value, int)):
            raise ParameterError(f"{where} must be an integer, got {value!r}")
        if self.type == "str" and not isinstance(value, str):
            raise ParameterError(f"{where} must be a string, got {value!r}")
        if self.type == "float" and (isinstance(value, bool) or not isinstance(value, (int, float))) \
                and not torch.is_tensor(value):
            raise ParameterError(f"{where} must be a number, got {value!r}")
        if self.choices is not None and value not in self.choices:
            raise ParameterError(f"{owner}: {self.name} {value!r} is not supported; choose one of "
                                 f"{list(self.choices)}")
        if self.type in ("float", "int") and not torch.is_tensor(value):
            self._range(torch.tensor(float(value)), where)
        return value

    def _range(self, v: torch.Tensor, where: str):
        if not bool(torch.isfinite(v).all()):
            raise ParameterError(f"{where} must be finite, got {v.tolist()}")
        if self.lo is not None and bool((v < self.lo).any()):
            raise ParameterError(f"{where} must be >= {self.lo}, got {v.tolist()}")
        if self.hi is not None and bool((v > self.hi).any()):
            raise ParameterError(f"{where} must be <= {self.hi}, got {v.tolist()}")

    def tensor(self, value, owner: str, device="cpu", dtype=None) -> torch.Tensor:
        """The value as a tensor: (3,) for 'rgb' and 'point', () for 'float'; range-checked.
        A tensor given by the caller is kept (with its autograd graph) after the check.
        dtype: float32, except float64 for positions ('point'), which the scene places in its
        render frame before rounding them to float32 (see Scene)."""
        t = value if torch.is_tensor(value) else None
        if dtype is None:
            dtype = torch.float64 if self.type == "point" else torch.float32
        if t is None:
            try:
                t = torch.as_tensor(value, dtype=dtype, device=device)
            except (TypeError, ValueError):
                raise ParameterError(f"{owner}: '{self.name}' must be numeric, got {value!r}") from None
        # a tensor of the right shape is kept as it is: a leaf that requires grad stays a leaf
        if self.type in ("rgb", "point"):
            if self.type == "rgb" and t.numel() == 1 and t.shape != (3,):
                t = t.reshape(1).expand(3).clone()
            if t.shape != (3,):
                what = "a scalar or an RGB triple" if self.type == "rgb" else "3 numbers"
                raise ParameterError(f"{owner}: '{self.name}' must be {what}, got shape {tuple(t.shape)}")
        else:
            if t.numel() != 1:
                raise ParameterError(f"{owner}: '{self.name}' must be a scalar, got shape {tuple(t.shape)}")
            if t.shape != ():
                t = t.reshape(())
        self._range(t.detach(), f"{owner}: '{self.name}'")
        return t


class Plugin:
    """Mixin of registered plugin classes: a name, a parameter table, `from_params`."""

    name: str = "plugin"
    parameters: tuple = ()
    description: str = ""
    keeps_orientation: bool = False  # shapes: see mcrender.scene.build.place_shape

    @classmethod
    def param(cls, name: str) -> Param:
        for p in cls.parameters:
            if p.name == name:
                return p
        raise UnknownParameterError(f"{cls.name} has no parameter {name!r}")

    @classmethod
    def from_params(cls, params: Dict[str, Any]):
        """Build from a checked mapping (every parameter present, defaults filled in)."""
        return cls(**params)


class Registry:
    """Name -> plugin for one kind. `register` is a class decorator (or a plain call)."""

    def __init__(self, kind: str):
        self.kind = kind
        self._items: Dict[str, Any] = {}

    def register(self, obj=None, *, name: Optional[str] = None, replace: bool = False):
        def deco(o):
            key = name or getattr(o, "name", None) or getattr(o, "__name__", None)
            if not key or key in ("plugin",):
                raise PluginError(f"a {self.kind} plugin needs a name")
            if key in self._items and not replace and self._items[key] is not o:
                raise PluginError(f"{self.kind} {key!r} is already registered (pass replace=True)")
            self._items[key] = o
            return o
        return deco(obj) if obj is not None else deco

    def unregister(self, name: str) -> None:
        self._items.pop(name, None)

    def __contains__(self, name) -> bool:
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def names(self) -> tuple:
        return tuple(self._items)

    def items(self):
        return self._items.items()

    def get(self, name: str, where=None, key=None):
        if name not in self._items:
            raise ConfigError(f"unknown {self.kind} {name!r}; choose one of {', '.join(self._items)}", where, key)
        return self._items[name]

    def __getitem__(self, name: str):
        return self.get(name)

    def checked(self, name: str, params: Dict[str, Any], where=None, key=None) -> Dict[str, Any]:
        """Unknown keys and missing required ones are errors; defaults are filled in."""
        cls = self.get(name, where, key)
        table = {p.name: p for p in cls.parameters}
        unknown = set(params) - set(table)
        if unknown:
            raise ConfigError(f"{self.kind} '{name}' has no parameter(s) {sorted(unknown)}; "
                              f"it takes {sorted(table) or 'none'}", where, key)
        out = {}
        for p in cls.parameters:
            if p.name in params:
                v = params[p.name]
                textured = isinstance(v, dict) or hasattr(v, "eval_as")  # a texture: checked when built
                if textured and not p.texture and p.type in ("float", "rgb"):
                    raise ConfigError(f"{self.kind} '{name}': '{p.name}' cannot be a texture", where, key)
                textured = textured and p.texture
                try:
                    out[p.name] = v if textured or p.type in ("rgb", "point", "ior", "bsdf", "any") else p.check(v, name)
                except ParameterError as exc:
                    raise ConfigError(str(exc), where, key) from None
            elif p.required:
                raise ConfigError(f"{self.kind} '{name}' needs parameter '{p.name}'", where, key)
            else:
                out[p.name] = p.default
        return out

    def build(self, name: str, params: Optional[Dict[str, Any]] = None, where=None, key=None, **context):
        """Check params against the table and build; errors name `where` (file) and `key`.

        context: extra keyword arguments that from_params accepts (e.g. base_dir for meshes)."""
        cls = self.get(name, where, key)
        values = self.checked(name, dict(params or {}), where, key)
        try:
            return cls.from_params(values, **context) if context else cls.from_params(values)
        except ConfigError:
            raise
        except (McRenderError, TypeError, ValueError) as exc:
            raise ConfigError(str(exc), where, key) from None

    def table(self) -> str:
        """A printable parameter table of every plugin of this kind."""
        lines = []
        for n, obj in self._items.items():
            if inspect.isclass(obj) or inspect.isfunction(obj):
                doc = getattr(obj, "description", "") or (inspect.getdoc(obj) or "").split("\n")[0]
            else:  # a value (an estimator preset): its fields
                doc = ", ".join(f"{k}={v!r}" for k, v in vars(obj).items())
            lines.append(f"{n}: {doc}")
            for p in getattr(obj, "parameters", ()):
                lines.append(f"    {p.describe()}")
            if inspect.isfunction(obj) and keyword_options(obj):
                lines.append(f"    options: {', '.join(keyword_options(obj))}")
        return "\n".join(lines)


BSDFS = Registry("material")
EMITTERS = Registry("emitter")
SHAPES = Registry("shape")
INTEGRATORS = Registry("integrator")
PRESETS = Registry("estimator preset")
HEURISTICS = Registry("MIS heuristic")
SAMPLERS = Registry("sampler")
FILTERS = Registry("reconstruction filter")
TEXTURES = Registry("texture")
ALL = {"bsdf": BSDFS, "emitter": EMITTERS, "shape": SHAPES, "integrator": INTEGRATORS,
       "estimator": PRESETS, "heuristic": HEURISTICS, "sampler": SAMPLERS, "filter": FILTERS,
       "texture": TEXTURES}

_loaded_files: Dict[str, object] = {}


def load_plugins(paths, base: Optional[Path] = None, where=None) -> None:
    """Import user plugin files (each registers its plugins when imported); paths are relative
    to `base`. A file is imported once per process."""
    for p in paths or ():
        path = Path(p)
        if base is not None and not path.is_absolute():
            path = Path(base) / path
        path = path.resolve()
        if str(path) in _loaded_files:
            continue
        if not path.is_file():
            raise ConfigError(f"plugin file not found: {path}", where, "plugins")
        mod_name = f"mcrender_user_plugin_{len(_loaded_files)}_{path.stem}"
        spec = importlib.util.spec_from_file_location(mod_name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module
        try:
            spec.loader.exec_module(module)
        except McRenderError:
            del sys.modules[mod_name]
            raise
        except Exception as exc:  # a broken user file: name it, one line
            del sys.modules[mod_name]
            raise ConfigError(f"plugin file {path} failed to import: {type(exc).__name__}: {exc}",
                              where, "plugins") from None
        _loaded_files[str(path)] = module


def keyword_options(fn: Callable) -> tuple:
    """Names of a function's keyword parameters (after its first positional one)."""
    ps = list(inspect.signature(fn).parameters.values())[1:]
    return tuple(p.name for p in ps if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY))
