"""User-facing errors: the entry point prints these as one line and exits non-zero."""


class SimSRError(Exception):
    """A problem with the user's input or machine, explained in one line."""


class ConfigError(SimSRError, ValueError):
    """A config value that is unknown or out of range."""


class RenderingError(SimSRError, RuntimeError):
    """No working OpenGL backend for headless MuJoCo rendering."""


class CheckpointError(SimSRError, RuntimeError):
    """A checkpoint or replay-buffer directory that is missing, damaged or incompatible."""


def one_line(text: str) -> str:
    """``text`` with every run of whitespace (newlines included) made one space."""
    return " ".join(str(text).split())
