"""Where ``prepare`` finds clips: folders (searched recursively), single files, and ``.zip`` archives, whose BVH and
AMASS members are read in place, one at a time (no unpacked copy on disk; memory in proportion to one clip).

A clip found in an archive is named ``ARCHIVE.zip::member/path.bvh``: that is the path ``open_clip`` reads, the
path error messages name, and the path ``meta.json`` keeps (with the archive as its root).
"""

from __future__ import annotations

import os
import warnings
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from kinetween.errors import AMASSError, BVHError, DatasetError

ARCHIVE_SEP = "::"
MAX_ARCHIVE_MEMBERS = 1_000_000  # a zip listing more entries than this is refused before it is walked


@dataclass(frozen=True)
class ClipSource:
    """One clip file: ``root`` indexes the sources given, ``rel`` is its path under that source (posix),
    ``path`` what ``open_clip`` reads, ``explicit`` whether the user named the file itself."""

    root: int
    rel: str
    path: str
    explicit: bool


def _is_clip(name: str) -> bool:
    # AMASS subject folders hold a shape.npz (betas and gender only) beside the motions.
    low = name.lower()
    return low.endswith(".bvh") or (low.endswith(".npz") and PurePosixPath(low).name != "shape.npz")


def _archive_members(archive: Path) -> list[str]:
    try:
        with zipfile.ZipFile(archive) as z:
            infos = z.infolist()
    except (OSError, zipfile.BadZipFile, ValueError) as err:
        raise DatasetError(f"{archive}: not a readable zip archive ({str(err)[:200]})") from None
    if len(infos) > MAX_ARCHIVE_MEMBERS:
        raise DatasetError(f"{archive}: {len(infos):,} members is more than kinetween reads ({MAX_ARCHIVE_MEMBERS:,})")
    # Members are posix paths; one that climbs out ("../x.bvh") or is absolute is named as it is but never extracted.
    return sorted(i.filename for i in infos if not i.is_dir() and _is_clip(i.filename))


def is_archive(path) -> bool:
    return str(path).lower().endswith(".zip")


def find_clips(sources) -> tuple[list[str], list[ClipSource]]:
    """(the sources as given, every clip under them): each source's clips sorted by path; a file reached twice
    (the same folder given twice, a folder and a file in it) is listed once."""
    if isinstance(sources, (str, os.PathLike)):
        sources = [sources]
    roots, found, seen = [], [], set()
    for i, src in enumerate(map(Path, sources)):
        roots.append(str(src))
        if src.is_dir():
            items = [(str(p), p.relative_to(src).as_posix(), False, p.resolve())
                     for p in sorted(src.rglob("*")) if p.is_file() and _is_clip(p.name)]
        elif src.is_file() and is_archive(src):
            resolved = src.resolve()
            items = [(f"{src}{ARCHIVE_SEP}{m}", m, False, f"{resolved}{ARCHIVE_SEP}{m}") for m in _archive_members(src)]
        elif src.is_file():
            items = [(str(src), src.name, True, src.resolve())]
        else:
            raise DatasetError(f"{src}: no such file or folder")
        for path, rel, explicit, key in items:
            if key not in seen:
                seen.add(key)
                found.append(ClipSource(i, rel, path, explicit))
    return roots, found


def split_archive_path(path: str) -> tuple[str, str | None]:
    """``ARCHIVE.zip::member`` -> (archive, member); a plain path -> (path, None)."""
    head, sep, member = str(path).partition(ARCHIVE_SEP)
    return (head, member) if sep and is_archive(head) else (str(path), None)


def open_clip(path: str):
    """The Motion of one clip: a BVH or AMASS ``.npz`` file, or such a member of a zip archive (``ARCHIVE.zip::m``).
    Raises BVHError / AMASSError naming the path."""
    from kinetween.data.amass import NeutralSkeletonWarning, load_amass
    from kinetween.data.bvh import load_bvh, read_bvh_stream

    archive, member = split_archive_path(path)
    amass = str(member if member is not None else path).lower().endswith(".npz")
    with warnings.catch_warnings():
        # AMASS clips all go on the neutral SMPL skeleton (betas ignored): one skeleton per dataset.
        warnings.simplefilter("ignore", NeutralSkeletonWarning)
        if member is None:
            return load_amass(path) if amass else load_bvh(path)
        try:
            with zipfile.ZipFile(archive) as z, z.open(member) as f:
                return load_amass(path, stream=f) if amass else read_bvh_stream(f, path)
        except KeyError:
            error = AMASSError(path, None, "no such member") if amass else BVHError(path, None, "no such member")
        except (OSError, EOFError, zlib.error, zipfile.BadZipFile, RuntimeError, NotImplementedError) as err:
            # RuntimeError: an encrypted member; NotImplementedError: a compression zipfile does not read.
            text = f"cannot read from the archive: {str(err)[:200]}"
            error = AMASSError(path, None, text) if amass else BVHError(path, None, text)
    raise error
