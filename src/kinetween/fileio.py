"""Atomic writes, the one home for them: a file or a folder is written under a temp name in the same folder and
renamed into place, so a reader sees the old version or the new one, never a partial one.

New files get ``0o666 & ~umask`` and folders ``0o777 & ~umask``, as ``open`` and ``mkdir`` would give them
(``mkstemp`` / ``mkdtemp`` make 0600 / 0700); an overwritten file keeps its permissions, as ``open(path, "w")``
would keep them (a private 0600 output stays private).

Also here: several files written all-or-nothing (``StagedFiles``), the folder swap and its crash recovery
(``write_dir_atomic``, ``recover_dir``), the run-folder lock (``RunLock``), the check that an output is not one
of the inputs (``check_outputs``), and the limits on what kinetween reads and makes (sizes are checked before
anything is allocated, so a hostile file or argument gets an error instead of a memory or time bomb).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import re
import shutil
import socket
import stat
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from kinetween.errors import KinetweenError

# --- limits ------------------------------------------------------------------------------------------------
# Frames x joints of any motion kinetween reads, resamples or generates: 4 M joint-frames is ~220 MB of
# rotations and translations (100 minutes of a 22-joint clip at 30 fps); every step's temporaries stay in
# proportion, so a command on any input stays under 1 GB.
MAX_JOINT_FRAMES = 4_000_000
MAX_JOINTS = 10_000          # joints of a skeleton
MAX_DEPTH = 4_096            # nesting depth of a BVH hierarchy
MAX_FPS = 10_000.0           # frame rates (a BVH Frame Time, --fps) ...
MIN_FPS = 1e-4               # ... and the slowest
MAX_OUTPUT_FRAMES = 10_000   # frames of one generated motion (in-betweening, at the model's rate)
MAX_SAMPLES = 100            # --samples
MAX_GENERATED_FRAMES = 50_000  # samples x output frames of one request (time: about a minute on a laptop CPU)
MAX_RENDER_FRAMES = 3_000    # frames of a GIF / MP4 preview (each ~0.3 MB of pixels while encoding)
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


# --- folders -----------------------------------------------------------------------------------------------

_RENAME_EXCHANGE = 2
_libc = None


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one atomic step (Linux ``renameat2(RENAME_EXCHANGE)``); False where unsupported."""
    global _libc
    if not hasattr(os, "uname") or os.uname().sysname != "Linux":
        return False
    try:
        if _libc is None:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = _libc.renameat2
    except (OSError, AttributeError):
        return False
    AT_FDCWD = -100
    if fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def _stale(entry: Path, stem: str, locked: bool) -> bool:
    """A leftover temp folder of ``stem`` (``.NAME.tmpPID-xxxx`` from a killed writer, or an older ``.NAME.tmpxxxx``)."""
    rest = entry.name[len(stem):]
    pid_text = rest.split("-", 1)[0]
    if pid_text.isdigit() and "-" in rest:
        pid = int(pid_text)
        return pid != os.getpid() and not _pid_alive(pid)
    if locked:
        return True
    try:
        return time.time() - entry.stat().st_mtime > 3600
    except OSError:
        return False


def recover_dir(path, *, locked: bool = False) -> list[str]:
    """Repair what a killed ``write_dir_atomic`` can leave: ``path`` missing but ``.NAME.old`` there (killed between
    the two renames of the fallback swap) -> renamed back; a ``.NAME.old`` beside a complete ``path``, and temp
    folders of dead writers, -> removed. ``locked``: the caller holds the folder's lock, so any temp folder is a
    leftover. Returns what was done, for a message."""
    path = Path(path)
    done = []
    parent = path.parent
    if not parent.is_dir():
        return done
    old = parent / f".{path.name}.old"
    if old.is_dir():
        if not path.exists():
            os.replace(old, path)
            done.append(f"restored {path} from {old.name}")
        else:
            shutil.rmtree(old, ignore_errors=True)
            done.append(f"removed {old.name}")
    stem = f".{path.name}.tmp"
    try:
        entries = [e for e in parent.iterdir() if e.name.startswith(stem)]
    except OSError:
        entries = []
    for e in entries:
        if e.is_dir() and _stale(e, stem, locked):
            shutil.rmtree(e, ignore_errors=True)
            done.append(f"removed {e.name}")
    return done


def write_dir_atomic(path, files: dict[str, Callable[[Path], object]]) -> None:
    """Write ``{name: writer(file_path)}`` into a fresh temp folder, then swap it in place of the folder ``path``
    (its old contents go entirely) with one atomic exchange of the two names; where the system has no exchange,
    with two renames (``path`` -> ``.NAME.old``, temp -> ``path``) that ``recover_dir`` completes after a crash.
    On error the temp folder is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    recover_dir(path)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=_tmp_prefix(path, "tmp")))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        for name, write in files.items():
            write(tmp / name)
        if path.exists() and _exchange(tmp, path):
            shutil.rmtree(tmp, ignore_errors=True)  # it now holds the old contents
            return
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


# --- the run-folder lock -----------------------------------------------------------------------------------

try:
    import fcntl
except ImportError:  # not POSIX: no locking
    fcntl = None

LOCK_NAME = ".lock"


class RunLock:
    """An exclusive lock on a folder (``flock`` of ``FOLDER/.lock``, released when the process ends, however it
    ends). A second holder gets a KinetweenError saying which process holds it. Use as a context manager; a
    folder that the lock created and that is still empty on release is removed again."""

    def __init__(self, folder, what: str = "run folder"):
        self.folder, self.what = Path(folder), what
        self._file = None
        self._created = False

    def acquire(self) -> "RunLock":
        if self.folder.exists() and not self.folder.is_dir():
            raise KinetweenError(f"{self.folder}: exists and is not a folder")
        self._created = not self.folder.exists()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            f = open(self.folder / LOCK_NAME, "a+")
        except OSError as err:
            from kinetween.errors import write_reason

            raise KinetweenError(f"{self.folder}: cannot write file: {write_reason(err)}") from None
        if fcntl is not None:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.seek(0)
                holder = f.read(200).strip() or "another process"
                f.close()
                raise KinetweenError(f"{self.folder}: {self.what} is in use by {holder}; wait for it to finish "
                                     f"or stop it") from None
        try:
            f.seek(0)
            f.truncate()
            f.write(f"process {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
            f.flush()
        except OSError:
            pass  # the lock holds without its note (a full disk)
        self._file = f
        return self

    def discard_if_new(self, keep=("last", "best")) -> None:
        """On a failure: a folder this lock created that holds none of ``keep`` is removed with all in it (a run
        that saved no checkpoint leaves nothing behind)."""
        if self._file is not None and self._created and not any((self.folder / k).exists() for k in keep):
            shutil.rmtree(self.folder, ignore_errors=True)
            self._created = False

    def release(self) -> None:
        if self._file is None:
            return
        try:
            if self._created and [p.name for p in self.folder.iterdir()] == [LOCK_NAME]:
                (self.folder / LOCK_NAME).unlink(missing_ok=True)
                self.folder.rmdir()
        except OSError:
            pass
        self._file.close()
        self._file = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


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
