"""Estimator configurations: which directions are sampled, how lights are sampled, how the
two are combined. Named presets (the registry `PRESETS`) cover the notes' estimators; research
code registers its own with `register_preset`."""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

from ..errors import ConfigError
from ..lights.area import SAMPLING_MODES
from ..registry import HEURISTICS, PRESETS, keyword_options
from . import heuristics  # noqa: F401  (registers the built-in heuristics)

DIRECTIONS = ("uniform", "cosine", "bsdf")
LIGHT_MODES = SAMPLING_MODES  # how a point on a light is sampled (mcrender.lights.area)


@dataclass(frozen=True)
class EstimatorConfig:
    """direction: 'uniform' (eq. 2) | 'cosine' | 'bsdf' (eq. 7) | None;
    light: 'area' (eq. 5) | 'solid_angle' | None; heuristic: MIS weights (eq. 15-18), a name in
    the HEURISTICS registry, or None (then a light-sampled estimator ignores emission found by
    direction sampling); beta / cutoff_alpha: options of the power and cutoff heuristics;
    n_dir / n_light: samples per shading point for the direct-lighting estimator;
    one_sample: one-sample MIS choosing the light technique with probability `light_prob`."""

    direction: str | None = "bsdf"
    light: str | None = "solid_angle"
    heuristic: str | None = "power"
    beta: float = 2.0
    cutoff_alpha: float = 0.1
    n_dir: int = 1
    n_light: int = 1
    one_sample: bool = False
    light_prob: float = 0.5

    def __post_init__(self):
        for name in ("n_dir", "n_light"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(f"{name} must be a whole number, got {v!r}")
        for name in ("beta", "cutoff_alpha", "light_prob"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
                raise ConfigError(f"{name} must be a number, got {v!r}")
        if not isinstance(self.one_sample, bool):
            raise ConfigError(f"one_sample must be true or false, got {self.one_sample!r}")
        if self.direction not in DIRECTIONS + (None,):
            raise ConfigError(f"direction must be one of {DIRECTIONS} or null, got {self.direction!r}")
        if self.light not in LIGHT_MODES + (None,):
            raise ConfigError(f"light must be one of {LIGHT_MODES} or null, got {self.light!r}")
        if self.heuristic is not None and self.heuristic not in HEURISTICS:
            raise ConfigError(f"heuristic must be one of {HEURISTICS.names()} or null, got {self.heuristic!r}")
        if self.direction is None and self.light is None:
            raise ConfigError("an estimator needs a direction or a light sampling technique")
        if self.n_dir < 0 or self.n_light < 0 or (self.n_dir == 0 and self.n_light == 0):
            raise ConfigError("n_dir and n_light must be >= 0 and not both 0")
        if not 0 < self.light_prob < 1 and self.one_sample:
            raise ConfigError("light_prob must be in (0, 1)")
        self._refuse_ignored()

    def _refuse_ignored(self):
        """No field may be set where nothing reads it: each such combination is an error that
        names the field and what to do instead."""
        d = {f.name: f.default for f in fields(EstimatorConfig)}
        if self.heuristic is not None and (self.direction is None or self.light is None):
            raise ConfigError(f"heuristic {self.heuristic!r} combines a direction and a light technique, but "
                              f"direction={self.direction!r}, light={self.light!r}; set heuristic: null")
        if self.one_sample and self.heuristic is None:
            raise ConfigError("one_sample MIS needs a heuristic (e.g. 'balance') and both techniques")
        if self.one_sample and (self.n_dir != 1 or self.n_light != 1):
            raise ConfigError("one_sample MIS draws one sample per point: n_dir and n_light must be 1 "
                              "(use one_sample: false for multi-sample MIS with several samples)")
        if not self.one_sample and self.light_prob != d["light_prob"]:
            raise ConfigError("light_prob is the technique probability of one-sample MIS; it needs one_sample: true")
        if self.light is not None and self.n_light == 0:
            raise ConfigError(f"n_light = 0 with light technique {self.light!r}: write light: null instead")
        if self.direction is not None and self.n_dir == 0:
            raise ConfigError(f"n_dir = 0 with direction technique {self.direction!r}: write direction: null instead")
        if self.light is None and self.n_light != d["n_light"]:
            raise ConfigError("n_light is set but no light technique is used (light: null)")
        if self.direction is None and self.n_dir != d["n_dir"]:
            raise ConfigError("n_dir is set but no direction technique is used (direction: null)")
        if self.heuristic is not None:
            accepted = keyword_options(HEURISTICS.get(self.heuristic))
            for opt in ("beta", "cutoff_alpha"):
                if getattr(self, opt) != d[opt] and opt not in accepted:
                    raise ConfigError(f"{opt} is set but heuristic {self.heuristic!r} does not take it "
                                      f"(it takes {list(accepted) or 'no options'})")
        elif self.beta != d["beta"] or self.cutoff_alpha != d["cutoff_alpha"]:
            raise ConfigError("beta / cutoff_alpha are options of a heuristic, but heuristic is null")

    @property
    def uses_mis(self) -> bool:
        return self.heuristic is not None and self.direction is not None and self.light is not None

    @property
    def dir_samples(self) -> int:
        return 0 if self.direction is None else self.n_dir

    @property
    def light_samples(self) -> int:
        return 0 if self.light is None else self.n_light

    def describe(self) -> str:
        """The techniques in a few words, for messages: e.g. 'bsdf + light (solid_angle), power MIS'."""
        parts = ([f"{self.n_dir}x {self.direction}" if self.n_dir != 1 else self.direction] if self.direction else []) + \
            ([f"{self.n_light}x light ({self.light})" if self.n_light != 1 else f"light ({self.light})"]
             if self.light else [])
        mis = f", {'one-sample ' if self.one_sample else ''}{self.heuristic} MIS" if self.heuristic else ""
        return " + ".join(parts) + mis

    @property
    def mis_options(self) -> dict:
        """Keyword options handed to the heuristic (each takes those it declares)."""
        return {"beta": self.beta, "cutoff_alpha": self.cutoff_alpha}


def register_preset(name: str, cfg: EstimatorConfig, replace_existing: bool = False) -> EstimatorConfig:
    """Make `name` a valid estimator preset everywhere (YAML, studies, --estimator)."""
    PRESETS.register(cfg, name=name, replace=replace_existing)
    return cfg


for _name, _cfg in {
    "uniform": EstimatorConfig("uniform", None, None),
    "cosine": EstimatorConfig("cosine", None, None),
    "bsdf": EstimatorConfig("bsdf", None, None),
    "light": EstimatorConfig(None, "solid_angle", None),
    "light_area": EstimatorConfig(None, "area", None),
    "light_solid_angle": EstimatorConfig(None, "solid_angle", None),
    "mis": EstimatorConfig("bsdf", "solid_angle", "power"),
    "mis_power": EstimatorConfig("bsdf", "solid_angle", "power"),
    "mis_balance": EstimatorConfig("bsdf", "solid_angle", "balance"),
    "mis_mean": EstimatorConfig("bsdf", "solid_angle", "mean"),
    "mis_maximum": EstimatorConfig("bsdf", "solid_angle", "maximum"),
    "mis_cutoff": EstimatorConfig("bsdf", "solid_angle", "cutoff"),
    "mis_onesample": EstimatorConfig("bsdf", "solid_angle", "balance", one_sample=True),
}.items():
    register_preset(_name, _cfg)

FIELDS = tuple(f.name for f in fields(EstimatorConfig))


def estimator_config(spec=None, **overrides) -> EstimatorConfig:
    """A preset name, a dict of fields (optionally with 'preset'), or a config; plus overrides."""
    if spec is None:
        spec = "mis"
    if isinstance(spec, EstimatorConfig):
        cfg = spec
    elif isinstance(spec, str):
        cfg = PRESETS.get(spec)
    elif isinstance(spec, dict):
        spec = dict(spec)
        base = estimator_config(spec.pop("preset", "mis"))
        unknown = set(spec) - set(FIELDS)
        if unknown:
            raise ConfigError(f"unknown estimator field(s) {sorted(unknown)}; known: {sorted(FIELDS)}")
        cfg = replace(base, **spec)
    else:
        raise ConfigError(f"estimator must be a name or a mapping, got {type(spec).__name__}")
    return replace(cfg, **overrides) if overrides else cfg
