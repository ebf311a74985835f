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
