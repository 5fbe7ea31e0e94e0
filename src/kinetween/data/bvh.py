"""BVH files: ``load_bvh(path) -> Motion`` and ``save_bvh(motion, path)``.

Any layout is read: position channels on the root only or on every joint (there the values replace the
offset), any rotation order per joint, End Sites, odd whitespace and Windows line endings. The MOTION block is
parsed in one vectorised pass; only when that pass finds a problem is the file walked line by line to name the
offending line, so errors are precise without slowing the common case.
"""

from __future__ import annotations

import io
import math
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from kinetween.data.motion import Motion
from kinetween.data.rotations import euler_to_quat, quat_to_euler
from kinetween.data.skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Skeleton
from kinetween.errors import BVHError

KNOWN_CHANNELS = POSITION_CHANNELS + ROTATION_CHANNELS


def _tokens_with_lines(lines, path):
    for lineno, line in enumerate(lines, start=1):
        for tok in line.split():
            yield tok, lineno


def _parse_hierarchy(lines, path):
    """Parse the lines between HIERARCHY and MOTION into a Skeleton."""
    toks = list(_tokens_with_lines(lines, path))
    pos = 0
    names, parents, offsets, channels, end_sites = [], [], [], [], {}

    def take(expect=None):
        nonlocal pos
        if pos >= len(toks):
            last = toks[-1][1] if toks else 1
            raise BVHError(path, last, f"unexpected end of HIERARCHY (expected {expect or 'more'})")
        tok, ln = toks[pos]
        pos += 1
        if expect is not None and tok.upper() != expect.upper():
            raise BVHError(path, ln, f"expected {expect!r}, got {tok!r}")
        return tok, ln

    def number(kind):
        tok, ln = take()
        try:
            value = float(tok)
        except ValueError:
            raise BVHError(path, ln, f"{kind}: expected a number, got {tok!r}") from None
        if not math.isfinite(value):
            raise BVHError(path, ln, f"{kind}: value {tok!r} is not finite")
        return value

    def offset():
        take("OFFSET")
        return [number("OFFSET") for _ in range(3)]

    def joint(parent):
        tok, ln = take()
        name = tok
        if name == "{":
            raise BVHError(path, ln, "joint without a name")
        take("{")
        j = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append(offset())
        chans = ()
        if pos < len(toks) and toks[pos][0].upper() == "CHANNELS":
            take()
            n_tok, n_ln = take()
            if not n_tok.isdigit():
                raise BVHError(path, n_ln, f"CHANNELS of {name!r}: expected a count, got {n_tok!r}")
            chans = tuple(take()[0] for _ in range(int(n_tok)))
            for c in chans:
                if c not in KNOWN_CHANNELS:
                    raise BVHError(path, n_ln, f"unknown channel {c!r} on joint {name!r}")
            if len(set(chans)) != len(chans):
                raise BVHError(path, n_ln, f"repeated channel on joint {name!r}")
        channels.append(chans)
        while True:
            tok, ln = take()
            key = tok.upper()
            if key == "}":
                return
            if key == "JOINT":
                joint(j)
            elif key == "END":
                take("Site")
                take("{")
                end_sites[j] = np.array(offset())
                take("}")
            else:
                raise BVHError(path, ln, f"unexpected {tok!r} in joint {name!r}")

    take("ROOT")
    joint(-1)
    if pos < len(toks):
        tok, ln = toks[pos]
        msg = "more than one ROOT is not supported" if tok.upper() == "ROOT" else f"unexpected {tok!r}"
        raise BVHError(path, ln, msg)
    return Skeleton(tuple(names), tuple(parents), np.array(offsets, dtype=np.float64), tuple(channels), end_sites)


def _find_bad_line(path, lines, first_line, num_channels, num_frames):
    """Slow path: walk the frame lines to name the first bad one. Always raises."""
    frame = 0
    for i, line in enumerate(lines):
        values = line.split()
        if not values:
            continue
        lineno = first_line + i
        if frame >= num_frames:
            raise BVHError(path, lineno, f"more frame lines than the {num_frames} declared")
        if len(values) != num_channels:
            raise BVHError(path, lineno, f"frame {frame}: expected {num_channels} channel values, got {len(values)}")
        for v in values:
            try:
                x = float(v)
            except ValueError:
                raise BVHError(path, lineno, f"frame {frame}: {v!r} is not a number") from None
            if not math.isfinite(x):
                raise BVHError(path, lineno, f"frame {frame}: value {v!r} is not finite")
        frame += 1
    raise BVHError(path, first_line + len(lines) - 1,
                   f"truncated MOTION: {num_frames} frames declared, {frame} found")


def _channel_columns(skeleton: Skeleton):
    """Start column of each joint's channels in a frame line, and the total count."""
    starts, total = [], 0
    for chans in skeleton.channels:
        starts.append(total)
        total += len(chans)
    return starts, total


def _header_value(line, key, path, lineno):
    head, _, rest = line.partition(":")
    if head.strip().lower() != key.lower():
        raise BVHError(path, lineno, f"expected '{key}:', got {line.strip()[:40]!r}")
    try:
        return float(rest)
    except ValueError:
        raise BVHError(path, lineno, f"{key}: expected a number, got {rest.strip()!r}") from None


_MOTION_RE = re.compile(r"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE | re.IGNORECASE)
_LINE_RE = re.compile(r"^[ \t]*(\S[^\r\n]*)\r?$", re.MULTILINE)


def read_bvh_text(text: str, path="<string>") -> Motion:
    """Parse BVH text (see ``load_bvh``)."""
    text = text.lstrip("\ufeff")
    first = text.split(None, 1)
    if not first or first[0].upper() != "HIERARCHY":
        raise BVHError(path, 1, "missing HIERARCHY")
    motion_match = _MOTION_RE.search(text)
    if motion_match is None:
        raise BVHError(path, text.count("\n") + 1, "missing MOTION")
    header_lines = text[: motion_match.start()].splitlines()
    h_idx = next(i for i, ln in enumerate(header_lines) if ln.strip())
    skeleton = _parse_hierarchy([""] * (h_idx + 1) + header_lines[h_idx + 1:], path)

    # "Frames: N" and "Frame Time: dt" on the next two non-blank lines.
    pos, header = motion_match.end(), []
    while len(header) < 2:
        m = _LINE_RE.search(text, pos)
        if m is None:
            raise BVHError(path, text.count("\n") + 1, "truncated MOTION header (expected 'Frames:' and 'Frame Time:')")
        header.append((text.count("\n", 0, m.start()) + 1, m.group(1)))
        pos = m.end()
    num_frames = _header_value(header[0][1], "Frames", path, header[0][0])
    frame_time = _header_value(header[1][1], "Frame Time", path, header[1][0])
    if num_frames != int(num_frames) or num_frames < 1:
        raise BVHError(path, header[0][0], f"Frames: must be a positive integer, got {num_frames:g}")
    if not (frame_time > 0 and math.isfinite(frame_time)):
        raise BVHError(path, header[1][0], f"Frame Time: must be positive, got {frame_time:g}")
    num_frames = int(num_frames)
    _, num_channels = _channel_columns(skeleton)
    if num_channels == 0:
        raise BVHError(path, header[1][0], "no channels in HIERARCHY")
    body = text[pos + 1:] if text[pos:pos + 1] == "\n" else text[pos:]
    body_first_line = header[1][0] + 1
    try:
        # numpy's C loadtxt checks every row's column count; on any problem fall back to the slow path
        # that names the line.
        data = np.loadtxt(io.StringIO(body), ndmin=2, comments=None, dtype=np.float64)
    except ValueError:
        data = None
    if data is None or data.shape != (num_frames, num_channels) or not np.isfinite(data).all():
        _find_bad_line(path, body.splitlines(), body_first_line, num_channels, num_frames)
    return _frames_to_motion(skeleton, data, _round_fps(1.0 / frame_time))


def _round_fps(fps: float) -> float:
    # "Frame Time: 0.0333333" means 30 fps; snap rates within 0.01 % of an integer.
    return float(round(fps)) if abs(fps - round(fps)) < 1e-4 * fps else fps


def _frames_to_motion(skeleton: Skeleton, data: np.ndarray, fps: float) -> Motion:
    T, J = data.shape[0], skeleton.num_joints
    starts, _ = _channel_columns(skeleton)
    positions = np.broadcast_to(skeleton.offsets, (T, J, 3)).copy()
    angles = np.zeros((T, J, 3))
    orders = []
    for j, chans in enumerate(skeleton.channels):
        rot_axes = ""
        for k, c in enumerate(chans):
            axis = "XYZ".index(c[0])
            if c in POSITION_CHANNELS:
                positions[:, j, axis] = data[:, starts[j] + k]
            else:
                angles[:, j, len(rot_axes)] = data[:, starts[j] + k]
                rot_axes += c[0]
        # Missing rotation axes carry zero angles, so appending them in any order is exact.
        orders.append(rot_axes + "".join(a for a in "XYZ" if a not in rot_axes))
    rotations = np.empty((T, J, 4))
    for order in set(orders):
        idx = [j for j, o in enumerate(orders) if o == order]
        rotations[:, idx] = euler_to_quat(angles[:, idx], order)
    return Motion(skeleton, fps, rotations, positions)


def load_bvh(path) -> Motion:
    """Read a BVH file into a Motion. Raises BVHError("path:line: ...") for anything malformed."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as err:
        raise BVHError(path, None, f"cannot read file: {err.strerror or err}") from None
    return read_bvh_text(text, path)


def _write_joint(out, skeleton: Skeleton, j: int, depth: int):
    pad = "  " * depth
    kind = "ROOT" if skeleton.parents[j] < 0 else "JOINT"
    out.write(f"{pad}{kind} {skeleton.names[j]}\n{pad}{{\n")
    out.write(f"{pad}  OFFSET {' '.join(f'{v:.6f}' for v in skeleton.offsets[j])}\n")
    if skeleton.channels[j]:
        out.write(f"{pad}  CHANNELS {len(skeleton.channels[j])} {' '.join(skeleton.channels[j])}\n")
    for k in skeleton.children(j):
        _write_joint(out, skeleton, k, depth + 1)
    if j in skeleton.end_sites:
        e = skeleton.end_sites[j]
        out.write(f"{pad}  End Site\n{pad}  {{\n{pad}    OFFSET {' '.join(f'{v:.6f}' for v in e)}\n{pad}  }}\n")
    out.write(f"{pad}}}\n")


def motion_to_channel_values(motion: Motion) -> np.ndarray:
    """(T, C) frame values in the skeleton's channel layout."""
    sk = motion.skeleton
    starts, total = _channel_columns(sk)
    data = np.zeros((motion.num_frames, total))
    by_order: dict[str, list[int]] = {}
    for j in range(sk.num_joints):
        if any(c in ROTATION_CHANNELS for c in sk.channels[j]):
            by_order.setdefault(_full_order(sk.channels[j]), []).append(j)
    angles = np.zeros((motion.num_frames, sk.num_joints, 3))
    for order, idx in by_order.items():
        angles[:, idx] = quat_to_euler(motion.local_rotations[:, idx], order)
    for j, chans in enumerate(sk.channels):
        r = 0
        for k, c in enumerate(chans):
            if c in POSITION_CHANNELS:
                data[:, starts[j] + k] = motion.local_positions[:, j, "XYZ".index(c[0])]
            else:
                data[:, starts[j] + k] = angles[:, j, r]
                r += 1
    return data


def _full_order(chans) -> str:
    axes = "".join(c[0] for c in chans if c in ROTATION_CHANNELS)
    return axes + "".join(a for a in "XYZ" if a not in axes)


def atomic_write(path, write_fn, mode="w"):
    """Write through a temp file in the same folder, then rename: no partial file on error."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            write_fn(f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def bvh_text(motion: Motion) -> str:
    out = io.StringIO()
    out.write("HIERARCHY\n")
    _write_joint(out, motion.skeleton, 0, 0)
    out.write(f"MOTION\nFrames: {motion.num_frames}\nFrame Time: {1.0 / motion.fps:.7f}\n")
    np.savetxt(out, motion_to_channel_values(motion), fmt="%.6f", delimiter=" ")
    return out.getvalue()


def save_bvh(motion: Motion, path) -> None:
    """Write a Motion as BVH in its skeleton's channel layout (atomic)."""
    if not np.isfinite(motion.local_rotations).all() or not np.isfinite(motion.local_positions).all():
        raise BVHError(path, None, "refusing to write non-finite values")
    text = bvh_text(motion)
    atomic_write(path, lambda f: f.write(text))
