"""BVH files: ``load_bvh(path) -> Motion`` and ``save_bvh(motion, path)``.

Any layout is read: position channels on the root only or on every joint (there the values replace the
offset), any rotation order per joint, End Sites, odd whitespace and Windows line endings. The file is read in
order, so the first problem in it is the one reported (``BVHError``: ``path:line: message``). The MOTION block
is parsed in one vectorised pass; only when that pass finds a problem is it walked line by line to name the
offending line, so errors are precise without slowing the common case. Line numbers count ``\\n`` only.

The reading is here and in ``bvh_hierarchy`` (the HIERARCHY) and ``bvh_frames`` (the frame lines); ``bvh_channels``
maps channel values to and from rotations and positions; ``bvh_write`` writes (``save_bvh``, ``bvh_text`` and
``iter_bvh`` are importable from here, with ``load_bvh``).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from kinetween.data.bvh_channels import _channel_columns, _frames_to_motion
from kinetween.data.bvh_frames import _BLOCK, _Lines, _read_frames
from kinetween.data.bvh_hierarchy import _parse_hierarchy, _show, _Tokens
from kinetween.data.bvh_write import bvh_text, iter_bvh, save_bvh  # noqa: F401 (load_bvh and save_bvh in one place)
from kinetween.data.motion import Motion
from kinetween.errors import BVHError
from kinetween.fileio import MAX_FPS, MAX_JOINT_FRAMES, MIN_FPS, open_regular

_MOTION_RE = re.compile(rb"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE | re.IGNORECASE)
HEADER_LIMIT = 16 << 20  # bytes before the MOTION line (a 10,000-joint hierarchy takes about 2 MB)
_BOM = b"\xef\xbb\xbf"


def _after_hierarchy(ts: _Tokens, motion_found: bool, complete: bool = True) -> None:
    """What follows the root's closing brace must be MOTION (on a line of its own)."""
    item = ts.peek()
    if item is None:
        if not motion_found:
            raise BVHError(ts.path, ts.end_line, "missing MOTION" if complete else
                           f"missing MOTION (none in the first {HEADER_LIMIT >> 20} MB)")
        return
    tok, ln = item
    if tok.upper() == "ROOT":
        raise BVHError(ts.path, ln, "more than one ROOT is not supported")
    if tok.upper() == "MOTION":
        raise BVHError(ts.path, ln, "MOTION must be on a line of its own")
    raise BVHError(ts.path, ln, f"expected MOTION after the HIERARCHY, got {_show(tok)}")


def _header_number(line: str, key: str, path, lineno: int) -> float:
    head, colon, rest = line.partition(":")
    if not colon or " ".join(head.split()).lower() != key.lower():
        raise BVHError(path, lineno, f"expected '{key}:', got {_show(line.strip())}")
    try:
        value = float(rest)
    except ValueError:
        raise BVHError(path, lineno, f"{key}: expected a number, got {_show(rest.strip())}") from None
    if not math.isfinite(value):
        raise BVHError(path, lineno, f"{key}: value {_show(rest.strip())} is not finite")
    return value


def read_bvh_text(text: str, path="<string>") -> Motion:
    """Parse BVH text (see ``load_bvh``)."""
    return _read(None, text.encode("utf-8", errors="replace"), path)


def _read(f, prefix: bytes, path) -> Motion:
    """``prefix``: the first bytes of the file (all of it when ``f`` is None); ``f``: the rest, read as needed."""
    complete = f is None
    while prefix.startswith(_BOM):
        prefix = prefix[len(_BOM):]
    rest = b""
    if not complete:
        cut = prefix.rfind(b"\n")
        if cut >= 0:  # a whole number of lines, so that MOTION is not matched on a partial line
            prefix, rest = prefix[:cut + 1], prefix[cut + 1:]
    motion_match = _MOTION_RE.search(prefix)
    # The hierarchy is parsed before MOTION's presence is judged, so that the first error in the file wins.
    if motion_match is not None:
        header = prefix[: motion_match.start()].decode("utf-8", errors="replace")
        motion_line = header.count("\n") + 1
        ts = _Tokens(header.split("\n"), path, motion_line, "MOTION")
    else:
        header = prefix.decode("utf-8", errors="replace")
        if complete:
            ts = _Tokens(header.split("\n"), path, _last_line(header), "end of file")
        else:
            ts = _Tokens(header.split("\n"), path, header.count("\n") + 1,
                         f"end of the first {HEADER_LIMIT >> 20} MB (no MOTION there)")
    skeleton = _parse_hierarchy(ts)
    _after_hierarchy(ts, motion_match is not None, complete)
    del header, ts

    lines = _Lines(f, prefix[motion_match.end():] + rest, motion_line - 1)
    del prefix, rest
    # "Frames: N" and "Frame Time: dt" on the next two non-blank lines (after the rest of the MOTION line).
    header_lines = []
    try:
        lines.readline(_BLOCK)
        while len(header_lines) < 2:
            raw = lines.readline(_BLOCK)
            if raw is None:
                raise BVHError(path, lines.last_line(), "truncated MOTION header (expected 'Frames:' and 'Frame Time:')")
            line = raw.decode("utf-8", errors="replace")
            if line.strip():
                header_lines.append((lines.lineno, line))
    except ValueError:
        raise BVHError(path, lines.lineno + 1, "line too long in the MOTION header") from None
    (frames_line, frames_text), (time_line, time_text) = header_lines
    num_frames = _header_number(frames_text, "Frames", path, frames_line)
    frame_time = _header_number(time_text, "Frame Time", path, time_line)
    if num_frames != int(num_frames) or num_frames < 1:
        raise BVHError(path, frames_line, f"Frames: must be a positive integer, got {num_frames:g}")
    if not (frame_time > 0 and math.isfinite(1.0 / frame_time)):
        raise BVHError(path, time_line, f"Frame Time: must be positive, got {frame_time:g}")
    if not MIN_FPS <= 1.0 / frame_time <= MAX_FPS:
        raise BVHError(path, time_line, f"Frame Time: {frame_time:g} s is {1.0 / frame_time:.3g} fps; kinetween reads "
                                        f"{MIN_FPS:g} to {MAX_FPS:g} fps")
    _, num_channels = _channel_columns(skeleton)
    if num_channels == 0:
        raise BVHError(path, time_line, "no channels in HIERARCHY")
    joints = skeleton.num_joints
    if num_frames * joints > MAX_JOINT_FRAMES:
        raise BVHError(path, frames_line, f"Frames: {num_frames:.0f} frames of {joints} joints is more than kinetween "
                                          f"reads ({MAX_JOINT_FRAMES:,} frames x joints)")
    data = _read_frames(lines, path, time_line, num_channels, int(num_frames))
    return _frames_to_motion(skeleton, data, _round_fps(1.0 / frame_time))


def _last_line(text: str) -> int:
    """Number of the last line (a final newline does not start another)."""
    return max(1, text.count("\n") + (0 if text.endswith("\n") else 1))


def _round_fps(fps: float) -> float:
    # "Frame Time: 0.0333333" means 30 fps; snap rates within 0.01 % of an integer.
    return float(round(fps)) if abs(fps - round(fps)) < 1e-4 * fps else fps


def load_bvh(path) -> Motion:
    """Read a BVH file into a Motion. Raises BVHError("path:line: ...") for anything malformed.

    Reading is bounded: at most ``HEADER_LIMIT`` bytes before MOTION, the declared frames (refused up front when
    frames x joints exceeds ``fileio.MAX_JOINT_FRAMES``), then at most about 1 MB more to check that no frame
    lines follow; a file of any size costs memory in proportion to its declared frames only."""
    path = Path(path)
    try:
        with open_regular(path) as f:
            prefix = f.read(HEADER_LIMIT)
            return _read(None if len(prefix) < HEADER_LIMIT else f, prefix, path)
    except OSError as err:
        raise BVHError(path, None, f"cannot read file: {err.strerror or err}") from None


def read_bvh_stream(f, path) -> Motion:
    """Read BVH from an open binary stream (a zip archive's member, say) with the bounds of ``load_bvh``;
    ``path`` is the name error messages give."""
    try:
        prefix = f.read(HEADER_LIMIT)
        return _read(None if len(prefix) < HEADER_LIMIT else f, prefix, path)
    except OSError as err:
        raise BVHError(path, None, f"cannot read file: {err.strerror or err}") from None
