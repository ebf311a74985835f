"""Emitters by kind (area, point, constant environment; registered in
`mcrender.registry.EMITTERS`), the light selector, and the LightSet that samples them."""
from .area import MIN_SOLID_ANGLE, SAMPLING_MODES, AreaEmitter  # noqa: F401
from .base import Emitter, LightSample  # noqa: F401
from .directional import DirectionalLight  # noqa: F401
from .environment import ConstantEnvironment  # noqa: F401
from .envmap import EnvironmentMap  # noqa: F401
from .lightset import LightSet  # noqa: F401
from .point import PointLight  # noqa: F401
from .selection import SELECTION, LightSelector  # noqa: F401
from .spot import SpotLight  # noqa: F401
