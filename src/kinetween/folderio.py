"""Folders written atomically and what guards them: ``write_dir_atomic`` writes a folder (a checkpoint, a
dataset) under a temp name and swaps it in whole, ``recover_dir`` repairs what a killed swap leaves, and
``RunLock`` keeps a second process off a run folder. Files are ``fileio.py``'s.
"""

from __future__ import annotations

import errno
import os
import shutil
import socket
import tempfile
import time
from pathlib import Path
from typing import Callable

from kinetween.errors import KinetweenError
from kinetween.fileio import _tmp_prefix, _umask

_RENAME_EXCHANGE = 2
_libc = None


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one atomic step (Linux ``renameat2(RENAME_EXCHANGE)``); False where unsupported."""
    global _libc
    if not hasattr(os, "uname") or os.uname().sysname != "Linux":
        return False
    import ctypes  # here, not at the top: ctypes.util costs every command's start-up 50 ms
    import ctypes.util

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
