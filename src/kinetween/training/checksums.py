"""A checkpoint folder's checksums: ``SHA256SUMS`` (``sha256sum -c`` format, one "HEX  NAME" line per file),
written over its files (``sums_text``, ``write_sums``), read (``read_sums``) and checked file by file where a file is
read (``_verify``: a flipped byte anywhere is a CheckpointError).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from kinetween.errors import CheckpointError, quote
from kinetween.fileio import open_regular, read_bytes_limited

SUMS = "SHA256SUMS"


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open_regular(path) as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sums_text(folder, names) -> str:
    """SHA256SUMS contents for ``names`` in ``folder`` (``sha256sum`` format: "HEX  NAME")."""
    return "".join(f"{_sha256_file(Path(folder) / n)}  {n}\n" for n in names)


def write_sums(folder, names=None) -> None:
    """(Re)write ``folder/SHA256SUMS`` over ``names`` (default: every other file in the folder)."""
    folder = Path(folder)
    if names is None:
        names = sorted(p.name for p in folder.iterdir() if p.is_file() and p.name != SUMS and not p.name.startswith("."))
    (folder / SUMS).write_text(sums_text(folder, names))


def read_sums(path) -> dict[str, str] | None:
    """{file name: sha256 hex} from ``path/SHA256SUMS``, None when the checkpoint has none (saved before them)."""
    path = Path(path)
    f = path / SUMS
    if not f.is_file():
        return None
    try:
        text = read_bytes_limited(f, 1 << 20, "checksum list").decode("utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{f}: cannot read the checksums ({getattr(err, 'strerror', None) or err})") from None
    sums = {}
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        digest, sep, name = line.partition("  ")
        name = name.lstrip("*")
        if not sep or len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest.lower()) or not name:
            raise CheckpointError(f"{f}:{i}: not a checksum line ({quote(line)})")
        sums[name] = digest.lower()
    return sums


def _verify(path: Path, name: str, sums: dict | None) -> None:
    """``path/name`` must match its checksum when the checkpoint has SHA256SUMS."""
    if sums is None:
        return
    f = path / name
    if name not in sums:
        raise CheckpointError(f"{f}: not listed in {SUMS}; the checkpoint is incomplete or was changed")
    try:
        actual = _sha256_file(f)
    except OSError as err:
        raise CheckpointError(f"{f}: cannot read file: {err.strerror or err}") from None
    if actual != sums[name]:
        raise CheckpointError(f"{f}: checksum mismatch with {SUMS} (the file is corrupt or was changed after it was "
                              f"saved)")
