"""Errors that name the file and the field at fault."""


class McRenderError(Exception):
    """Base class of every error raised for bad user input."""


class MeshError(McRenderError):
    pass


class ConfigError(McRenderError):
    """A scene or study description is malformed: the message names file and key path."""

    def __init__(self, message: str, file=None, key=None, line=None):
        where = []
        if file is not None:
            where.append(str(file) + (f":{line}" if line is not None else ""))
        if key:
            where.append(str(key))
        prefix = (": ".join(where) + ": ") if where else ""
        super().__init__(prefix + message)
        self.file, self.key, self.line = file, key, line


class ParameterError(McRenderError, ValueError):
    """An invalid material / light parameter (negative roughness, reflectance > 1, ...)."""


def read_yaml(path, what: str = "file"):
    """Parse a YAML file; a missing file or a syntax error is a ConfigError naming file and line."""
    from pathlib import Path

    import yaml

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{what} not found", path)
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise ConfigError(f"malformed YAML: {getattr(exc, 'problem', exc)}", path,
                          line=None if line is None else line + 1) from None


class UnknownParameterError(McRenderError, KeyError):
    """A scene parameter name that no object of the scene owns."""

    def __str__(self):  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class InputError(McRenderError, ValueError):
    """A bad argument to a library function (image shapes, metric names, backend names, ...)."""


class PluginError(McRenderError, ValueError):
    """A plugin definition that cannot be registered (no name, a name taken, a bad table)."""


class NumericalError(McRenderError, FloatingPointError):
    """Strict mode: a non-finite value appeared (names the pixel, depth, technique, material)."""
