"""Errors the library raises for bad input. Each message names the file, line, frame or argument."""

from __future__ import annotations


class KinetweenError(Exception):
    """Base class: a problem with the user's input, reported as one line by the CLI.

    ``param``: the parameter at fault, by its library keyword name (``keyframes``, ``num_samples``), when there is
    one; the message starts with it (``"keyframes: frame 80 is ..."``), or with it and the place within it or the
    file it concerns (``param="joints: frame 40"``, ``"walk.bvh: path_from"``). ``named`` renames it, so that the
    CLI says ``--samples`` where the library says ``num_samples``; the server's JSON fields are the library's names."""

    param: str | None = None

    def __init__(self, message="", *, param: str | None = None):
        super().__init__(message)
        self.param = param

    def named(self, names: dict[str, str]) -> str:
        """The message with its parameter renamed by ``names`` (library name -> the caller's name for it)."""
        text, p = str(self), self.param
        if not p or not text.startswith(p):
            return text
        parts = p.split(": ")
        for i, part in enumerate(parts):
            if part in names:
                parts[i] = names[part]
                return ": ".join(parts) + text[len(p):]
        return text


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


def quote(text, limit: int = 40) -> str:
    """``repr`` of a name or token from a user's file, cut to a short prefix: a 10 MB joint name must not make a
    10 MB error message."""
    text = str(text)
    return repr(text if len(text) <= limit else text[:limit - 3] + "...")


def write_reason(err: OSError) -> str:
    """Why a write failed, for a message "PATH: cannot write file: REASON": a full disk (or quota, or file size
    limit) reads "no space left on device"."""
    import errno

    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return "no space left on device"
    if err.errno == errno.EFBIG:
        return "no space left (file size limit reached)"
    return str(err.strerror or err)


def write_error(path, err: OSError) -> KinetweenError:
    """The one-line KinetweenError for a failed write of ``path``."""
    return KinetweenError(f"{path}: cannot write file: {write_reason(err)}")


class RetargetError(KinetweenError):
    """A rig whose joints cannot be mapped onto the model's body, or a mapping file that does not fit the rig."""
