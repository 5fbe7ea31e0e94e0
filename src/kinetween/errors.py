"""Errors the library raises for bad input. Each message names the file, line, frame or argument."""

from __future__ import annotations


class KinetweenError(Exception):
    """Base class: a problem with the user's input, reported as one line by the CLI."""


class BVHError(KinetweenError):
    """A BVH file that cannot be read. ``str(err)`` is ``path:line: message``."""

    def __init__(self, path, line: int | None, message: str):
        self.path, self.line = str(path), line
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


class KeyframeError(KinetweenError):
    """Key frames that are out of range, repeated, or more than the model supports."""


class ConfigError(KinetweenError):
    """A bad configuration key, value or preset name."""


class CheckpointError(KinetweenError):
    """A missing, corrupt or incompatible checkpoint."""


class DatasetError(KinetweenError):
    """A prepared dataset that is missing, corrupt, or whose clips disagree on the skeleton."""


class AMASSError(KinetweenError):
    """An AMASS ``.npz`` motion (or SMPL body-model file) that cannot be read. ``str(err)`` is
    ``path: key 'name': message`` (or ``path: message`` when no single key is at fault)."""

    def __init__(self, path, key: str | None, message: str):
        self.path, self.key = str(path), key
        super().__init__(f"{self.path}: key {key!r}: {message}" if key else f"{self.path}: {message}")


class GLTFError(KinetweenError):
    """A motion that cannot be written as glTF, or a glTF file that cannot be written."""
