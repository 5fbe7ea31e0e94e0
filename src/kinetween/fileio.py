"""Atomic writes, the one home for them: a file or a folder is written under a temp name in the same folder and
renamed into place, so a reader sees the old version or the new one, never a partial one.

New files get ``0o666 & ~umask`` and folders ``0o777 & ~umask``, as ``open`` and ``mkdir`` would give them
(``mkstemp`` / ``mkdtemp`` make 0600 / 0700); an overwritten file takes the new mode, not the old one's.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temp path next to ``path`` (ending in ``suffix``, for writers that go by the extension); on
    success it replaces ``path``, on any exception it is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_open(path, mode: str = "w", **kwargs):
    """``open`` for writing (``"w"`` or ``"wb"``), atomically: the file appears when the block ends without error."""
    with atomic_path(path) as tmp, open(tmp, mode, **kwargs) as f:
        yield f


def write_text_atomic(path, text: str, encoding: str = "utf-8") -> None:
    with atomic_open(path, "w", encoding=encoding) as f:
        f.write(text)


def write_bytes_atomic(path, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def write_dir_atomic(path, files: dict[str, Callable[[Path], object]]) -> None:
    """Write ``{name: writer(file_path)}`` into a fresh temp folder, then swap it in place of the folder ``path``
    (its old contents go entirely). On error the temp folder is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.tmp"))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        for name, write in files.items():
            write(tmp / name)
        old = path.with_name(f".{path.name}.old")
        if old.exists():
            shutil.rmtree(old)
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
        if old.exists():
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def display_path(path) -> str:
    """How results record a path: relative to the working directory when it is inside it, else its last part
    (never an absolute machine path)."""
    p = Path(path).resolve()
    try:
        return p.relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return p.name
