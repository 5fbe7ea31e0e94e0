"""Atomic writes, the one home for them: a file or a folder is written under a temp name in the same folder and
renamed into place, so a reader sees the old version or the new one, never a partial one. Files are here,
folders in ``folderio.py``.

New files get ``0o666 & ~umask`` and folders ``0o777 & ~umask``, as ``open`` and ``mkdir`` would give them
(``mkstemp`` / ``mkdtemp`` make 0600 / 0700); an overwritten file keeps its permissions, as ``open(path, "w")``
would keep them (a private 0600 output stays private).

Also here: several files written all-or-nothing (``StagedFiles``), the check that an output is not one of the
inputs (``check_outputs``), and the limits on what kinetween reads and makes (sizes are checked before anything
is allocated, so a hostile file or argument gets an error instead of a memory or time bomb). The folder swap and
its crash recovery (``write_dir_atomic``, ``recover_dir``) and the run-folder lock (``RunLock``) are
``folderio.py``'s.
"""

from __future__ import annotations

import errno
import os
import re
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from kinetween.config import MAX_GENERATED_FRAMES, MAX_OUTPUT_FRAMES, MAX_RENDER_FRAMES, MAX_SAMPLES  # noqa: F401
from kinetween.errors import KinetweenError

# --- limits (those on one request are config's, imported above for the readers and writers that use them) ---
# Frames x joints of any motion kinetween reads, resamples or generates: 4 M joint-frames is ~220 MB of
# rotations and translations (100 minutes of a 22-joint clip at 30 fps); every step's temporaries stay in
# proportion, so a command on any input stays under 1 GB.
MAX_JOINT_FRAMES = 4_000_000
MAX_JOINTS = 10_000          # joints of a skeleton
MAX_DEPTH = 4_096            # nesting depth of a BVH hierarchy
MAX_FPS = 10_000.0           # frame rates (a BVH Frame Time, --fps) ...
MIN_FPS = 1e-4               # ... and the slowest
MAX_JSON_BYTES = 64 << 20    # job lists, checkpoint and dataset JSON
MAX_JSON_DEPTH = 64          # nesting of those JSON files


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def new_file_mode() -> int:
    return 0o666 & ~_umask()


def mode_for(path) -> int:
    """The permissions a write of ``path`` gives it: those of the file it replaces, else ``new_file_mode()``."""
    try:
        st = os.stat(path)
    except OSError:
        return new_file_mode()
    return stat.S_IMODE(st.st_mode) if stat.S_ISREG(st.st_mode) else new_file_mode()


def _tmp_prefix(path: Path, kind: str = "") -> str:
    # The writer's pid is in the name, so that a leftover of a killed process can be told from a live write.
    return f".{path.name}.{kind}{os.getpid()}-"


@contextmanager
def atomic_path(path, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temp path next to ``path`` (ending in ``suffix``, for writers that go by the extension); on
    success it replaces ``path``, on any exception it is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=_tmp_prefix(path), suffix=suffix)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, mode_for(path))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


class StagedFiles:
    """Several outputs written all or nothing: ``path_for(final)`` gives a temp path beside ``final`` (with its
    suffix, for writers that go by the extension); leaving the ``with`` block without error renames every temp
    file into place, an error removes them all, so a failure on the third file leaves no first or second."""

    def __init__(self):
        self._items: list[tuple[Path, Path]] = []

    def path_for(self, final) -> Path:
        final = Path(final)
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=final.parent, prefix=_tmp_prefix(final), suffix=".tmp" + final.suffix)
        os.close(fd)
        self._items.append((Path(name), final))
        return Path(name)

    def write(self, final, writer: Callable[[Path], object]) -> Path:
        """``writer(temp_path)``; a KinetweenError or OSError from it is reported under ``final``'s name."""
        from kinetween.errors import write_error

        tmp = self.path_for(final)
        try:
            writer(tmp)
        except KinetweenError as err:
            raise KinetweenError(str(err).replace(str(tmp), str(final))) from None
        except OSError as err:
            raise write_error(final, err) from None
        return Path(final)

    def commit(self) -> None:
        for tmp, final in self._items:
            os.chmod(tmp, mode_for(final))
        for tmp, final in self._items:
            os.replace(tmp, final)
        self._items = []

    def discard(self) -> None:
        for tmp, _ in self._items:
            tmp.unlink(missing_ok=True)
        self._items = []

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        if exc_type is None:
            try:
                self.commit()
            except BaseException:
                self.discard()
                raise
        else:
            self.discard()
        return False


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


# --- outputs that would destroy inputs ---------------------------------------------------------------------

def _same(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def check_outputs(outputs, inputs, what: str = "output") -> None:
    """Refuse when an output path resolves to one of the inputs (also through links) or two outputs coincide:
    writing it would replace the user's file."""
    outs = [Path(o) for o in outputs if o is not None]
    ins = [Path(i) for i in inputs if i is not None]
    for o in outs:
        for i in ins:
            if _same(o, i):
                raise KinetweenError(f"{o}: this {what} is the input file {i}; refusing to overwrite it (choose "
                                     f"another output name)")
    for k, o in enumerate(outs):
        for other in outs[:k]:
            if _same(o, other):
                raise KinetweenError(f"{o}: written twice (also as {other}); choose distinct output names")


def open_regular(path):
    """``open(path, "rb")`` for a regular file only: a FIFO, a device or a folder is an OSError at once (opening a
    FIFO would wait for a writer forever; /dev/zero would never end)."""
    import stat

    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.EINVAL, "not a regular file", str(path))
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes_limited(path, limit: int, what: str = "file") -> bytes:
    """The file's bytes, refusing one larger than ``limit`` before reading it. OSError propagates."""
    path = Path(path)
    with open_regular(path) as f:
        size = os.fstat(f.fileno()).st_size
        if size > limit:
            raise KinetweenError(f"{path}: {size / 1e6:.1f} MB is too large for a {what} (at most {limit / 1e6:.0f} MB)")
        data = f.read(limit + 1)
    if len(data) > limit:
        raise KinetweenError(f"{path}: too large for a {what} (at most {limit / 1e6:.0f} MB)")
    return data


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.S)
_NOT_BRACKETS = bytes(c for c in range(256) if c not in b"[]{}")


def json_depth_ok(text: str, limit: int = MAX_JSON_DEPTH) -> bool:
    """False when brackets nest deeper than ``limit`` (outside strings): checked before ``json.loads``, which would
    recurse once per level."""
    if text.count("[") + text.count("{") <= limit:
        return True
    brackets = _JSON_STRING.sub("", text).encode("utf-8", "replace").translate(None, _NOT_BRACKETS)
    depth = 0
    for c in brackets:
        depth += 1 if c in (91, 123) else -1
        if depth > limit:
            return False
    return True


def display_path(path) -> str:
    """How results record a path: relative to the working directory when it is inside it, else its last part
    (never an absolute machine path)."""
    p = Path(path).resolve()
    try:
        return p.relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return p.name
