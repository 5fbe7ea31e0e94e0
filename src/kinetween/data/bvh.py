"""BVH files: ``load_bvh(path) -> Motion`` and ``save_bvh(motion, path)``.

Any layout is read: position channels on the root only or on every joint (there the values replace the
offset), any rotation order per joint, End Sites, odd whitespace and Windows line endings. The file is read in
order, so the first problem in it is the one reported (``BVHError``: ``path:line: message``). The MOTION block
is parsed in one vectorised pass; only when that pass finds a problem is it walked line by line to name the
offending line, so errors are precise without slowing the common case. Line numbers count ``\\n`` only.
"""

from __future__ import annotations

import io
import math
import re
from pathlib import Path

import numpy as np

from kinetween.data.motion import Motion
from kinetween.data.rotations import quat_to_euler
from kinetween.data.skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Skeleton
from kinetween.errors import BVHError
from kinetween.fileio import write_text_atomic

KNOWN_CHANNELS = POSITION_CHANNELS + ROTATION_CHANNELS
_COUNT_RE = re.compile(r"[0-9]+\Z")  # ASCII digits only: str.isdigit() admits "²", which int() rejects


class _Tokens:
    """Whitespace-separated tokens of the HIERARCHY with their line numbers, produced lazily so that an error
    near the top of a large file costs nothing; ``end_where`` names what stops the stream (MOTION or the end)."""

    def __init__(self, lines, path, end_line: int, end_where: str):
        self._it = ((tok, ln) for ln, line in enumerate(lines, start=1) for tok in line.split())
        self._next = None
        self.path, self.end_line, self.end_where = path, end_line, end_where

    def peek(self):
        if self._next is None:
            self._next = next(self._it, None)
        return self._next

    def take(self, expect: str | None = None, what: str | None = None):
        item = self.peek()
        self._next = None
        wanted = repr(expect) if expect else what or "more"
        if item is None:
            raise BVHError(self.path, self.end_line, f"unexpected {self.end_where} inside HIERARCHY, expected {wanted}")
        tok, ln = item
        if expect is not None and tok.upper() != expect.upper():
            raise BVHError(self.path, ln, f"expected {wanted}, got {_show(tok)}")
        return tok, ln

    def number(self, kind: str) -> float:
        tok, ln = self.take(what=f"a number ({kind})")
        try:
            value = float(tok)
        except ValueError:
            raise BVHError(self.path, ln, f"{kind}: expected a number, got {_show(tok)}") from None
        if not math.isfinite(value):
            raise BVHError(self.path, ln, f"{kind}: value {_show(tok)} is not finite")
        return value


def _show(tok: str) -> str:
    return repr(tok if len(tok) <= 40 else tok[:37] + "...")


def _channel_name(tok: str) -> str:
    # "XROTATION" and "xrotation" occur in the wild; store the canonical spelling.
    return tok[:1].upper() + tok[1:].lower()


def _parse_hierarchy(ts: _Tokens) -> Skeleton:
    """Read ``HIERARCHY ROOT name { ... }`` from the token stream into a Skeleton (iteratively: no recursion
    limit on deep hierarchies). Leaves the stream just after the root's closing brace."""
    path = ts.path
    names, parents, offsets, channels, end_sites = [], [], [], [], {}

    def open_joint(parent: int) -> int:
        name, ln = ts.take(what="a joint name")
        if name in ("{", "}"):
            raise BVHError(path, ln, "joint without a name")
        if name in names:
            raise BVHError(path, ln, f"duplicate joint name {name!r}")
        ts.take("{")
        ts.take("OFFSET")
        offsets.append([ts.number(f"OFFSET of {name!r}") for _ in range(3)])
        names.append(name)
        parents.append(parent)
        chans: tuple[str, ...] = ()
        nxt = ts.peek()
        if nxt is not None and nxt[0].upper() == "CHANNELS":
            ts.take()
            n_tok, n_ln = ts.take(what="a channel count")
            if not _COUNT_RE.match(n_tok):
                raise BVHError(path, n_ln, f"CHANNELS of {name!r}: expected a count, got {_show(n_tok)}")
            raw = [ts.take(what="a channel name") for _ in range(int(n_tok))]
            chans = tuple(_channel_name(c) for c, _ in raw)
            for c, (tok, c_ln) in zip(chans, raw):
                if c not in KNOWN_CHANNELS:
                    raise BVHError(path, c_ln, f"unknown channel {_show(tok)} on joint {name!r}")
            if len(set(chans)) != len(chans):
                raise BVHError(path, n_ln, f"repeated channel on joint {name!r}")
        channels.append(chans)
        return len(names) - 1

    first = ts.peek()
    if first is None or first[0].upper() != "HIERARCHY":
        raise BVHError(path, first[1] if first else 1,
                       "missing HIERARCHY" + (f" (the file starts with {_show(first[0])})" if first else ""))
    ts.take()
    ts.take("ROOT")
    stack = [open_joint(-1)]
    while stack:
        tok, ln = ts.take(what="JOINT, End Site or '}' (a brace is not closed)")
        key = tok.upper()
        if key == "}":
            stack.pop()
        elif key == "JOINT":
            stack.append(open_joint(stack[-1]))
        elif key == "END":
            j = stack[-1]
            ts.take("Site")
            if j in end_sites:
                raise BVHError(path, ln, f"second End Site in joint {names[j]!r}")
            ts.take("{")
            ts.take("OFFSET")
            end_sites[j] = np.array([ts.number(f"End Site OFFSET of {names[j]!r}") for _ in range(3)])
            ts.take("}")
        else:
            raise BVHError(path, ln, f"unexpected {_show(tok)} in joint {names[stack[-1]]!r}")
    return Skeleton(tuple(names), tuple(parents), np.array(offsets, dtype=np.float64), tuple(channels), end_sites)


def _after_hierarchy(ts: _Tokens, motion_found: bool) -> None:
    """What follows the root's closing brace must be MOTION (on a line of its own)."""
    item = ts.peek()
    if item is None:
        if not motion_found:
            raise BVHError(ts.path, ts.end_line, "missing MOTION")
        return
    tok, ln = item
    if tok.upper() == "ROOT":
        raise BVHError(ts.path, ln, "more than one ROOT is not supported")
    if tok.upper() == "MOTION":
        raise BVHError(ts.path, ln, "MOTION must be on a line of its own")
    raise BVHError(ts.path, ln, f"expected MOTION after the HIERARCHY, got {_show(tok)}")


def _parse_frames_slow(path, body: str, first_line: int, num_channels: int, num_frames: int) -> np.ndarray:
    """Walk the frame lines with Python's float(): names the first bad line, or returns the (T, C) values when
    there is none (the few spellings numpy rejects and Python accepts, such as "1_0", are read)."""
    rows, last = [], first_line - 1
    for i, line in enumerate(body.split("\n")):
        values = line.split()
        if not values:
            continue
        lineno = last = first_line + i
        frame = len(rows)
        if frame >= num_frames:
            raise BVHError(path, lineno, f"more frame lines than the {num_frames} declared")
        if len(values) != num_channels:
            raise BVHError(path, lineno, f"frame {frame}: expected {num_channels} channel values, got {len(values)}")
        row = []
        for v in values:
            try:
                x = float(v)
            except ValueError:
                raise BVHError(path, lineno, f"frame {frame}: {_show(v)} is not a number") from None
            if not math.isfinite(x):
                raise BVHError(path, lineno, f"frame {frame}: value {_show(v)} is not finite")
            row.append(x)
        rows.append(row)
    if len(rows) < num_frames:
        raise BVHError(path, last, f"truncated MOTION: {num_frames} frames declared, {len(rows)} found")
    return np.array(rows, dtype=np.float64)


def _channel_columns(skeleton: Skeleton):
    """Start column of each joint's channels in a frame line, and the total count."""
    starts, total = [], 0
    for chans in skeleton.channels:
        starts.append(total)
        total += len(chans)
    return starts, total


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


_MOTION_RE = re.compile(r"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE | re.IGNORECASE)


def _last_line(text: str) -> int:
    """Number of the last line (a final newline does not start another)."""
    return max(1, text.count("\n") + (0 if text.endswith("\n") else 1))


def read_bvh_text(text: str, path="<string>") -> Motion:
    """Parse BVH text (see ``load_bvh``)."""
    text = text.lstrip("\ufeff")
    motion_match = _MOTION_RE.search(text)
    # The hierarchy is parsed before MOTION's presence is judged, so that the first error in the file wins.
    if motion_match is not None:
        header = text[: motion_match.start()]
        motion_line = header.count("\n") + 1
        ts = _Tokens(header.split("\n"), path, motion_line, "MOTION")
    else:
        ts = _Tokens(text.split("\n"), path, _last_line(text), "end of file")
    skeleton = _parse_hierarchy(ts)
    _after_hierarchy(ts, motion_match is not None)

    # "Frames: N" and "Frame Time: dt" on the next two non-blank lines.
    pos, lineno, header_lines = motion_match.end(), motion_line, []
    while len(header_lines) < 2:
        nl = text.find("\n", pos)
        if nl < 0:
            raise BVHError(path, _last_line(text),
                           "truncated MOTION header (expected 'Frames:' and 'Frame Time:')")
        pos, lineno = nl + 1, lineno + 1
        end = text.find("\n", pos)
        line = text[pos: end if end >= 0 else len(text)]
        if line.strip():
            header_lines.append((lineno, line))
        pos = end if end >= 0 else len(text)
    (frames_line, frames_text), (time_line, time_text) = header_lines
    num_frames = _header_number(frames_text, "Frames", path, frames_line)
    frame_time = _header_number(time_text, "Frame Time", path, time_line)
    if num_frames != int(num_frames) or num_frames < 1:
        raise BVHError(path, frames_line, f"Frames: must be a positive integer, got {num_frames:g}")
    if not (frame_time > 0 and math.isfinite(1.0 / frame_time)):
        raise BVHError(path, time_line, f"Frame Time: must be positive, got {frame_time:g}")
    num_frames = int(num_frames)
    _, num_channels = _channel_columns(skeleton)
    if num_channels == 0:
        raise BVHError(path, time_line, "no channels in HIERARCHY")
    body = text[pos + 1:]
    data = None
    if body and not body.isspace():  # (loadtxt would warn about an empty input)
        try:
            # numpy's C loadtxt checks every row's column count; on any problem the slow path names the line.
            # A list of lines parses a little faster than a StringIO.
            data = np.loadtxt(body.splitlines(), ndmin=2, comments=None, dtype=np.float64)
        except ValueError:
            pass
    if data is None or data.shape != (num_frames, num_channels) or not np.isfinite(data).all():
        data = _parse_frames_slow(path, body, time_line + 1, num_channels, num_frames)
    return _frames_to_motion(skeleton, data, _round_fps(1.0 / frame_time))


def _round_fps(fps: float) -> float:
    # "Frame Time: 0.0333333" means 30 fps; snap rates within 0.01 % of an integer.
    return float(round(fps)) if abs(fps - round(fps)) < 1e-4 * fps else fps


_EVEN_ORDERS = ("XYZ", "YZX", "ZXY")  # cyclic permutations of XYZ


def euler_to_quat_per_joint(angles_deg: np.ndarray, orders) -> np.ndarray:
    """(T, J, 3) degrees with one intrinsic order per joint -> (T, J, 4) XYZW.

    The same as ``rotations.euler_to_quat`` (tests check it to 1e-14), in plain numpy: going through roma and
    torch took 70 % of ``load_bvh``'s time (about 3 us a rotation). For an order a, b, c of distinct axes,
    q = (c1 + s1 e_a)(c2 + s2 e_b)(c3 + s3 e_c) with half-angle sines and cosines; with sigma = +1 for a cyclic
    order and -1 otherwise, e_a e_b = sigma e_c, e_b e_c = sigma e_a, e_a e_c = -sigma e_b, e_a e_b e_c = -sigma.
    """
    T, J, _ = angles_deg.shape
    half = np.moveaxis(angles_deg, -1, 0) * (np.pi / 360.0)  # (3, T, J), contiguous per angle
    sin, cos = np.sin(half), np.cos(half)
    out = np.empty((T, J, 4))
    groups: dict[str, list[int]] = {}
    for j, order in enumerate(orders):
        groups.setdefault(order, []).append(j)
    for order, idx in groups.items():
        sel = slice(None) if len(idx) == J else np.array(idx)
        s1, s2, s3 = (sin[k][:, sel] for k in range(3))
        c1, c2, c3 = (cos[k][:, sel] for k in range(3))
        a, b, c = ("XYZ".index(axis) for axis in order)
        sigma = 1.0 if order in _EVEN_ORDERS else -1.0
        cc, ss, sc, cs = c1 * c2, s1 * s2, s1 * c2, c1 * s2
        out[:, sel, 3] = cc * c3 - sigma * ss * s3
        out[:, sel, a] = sc * c3 + sigma * cs * s3
        out[:, sel, b] = cs * c3 - sigma * sc * s3
        out[:, sel, c] = cc * s3 + sigma * ss * c3
    return out


def _frames_to_motion(skeleton: Skeleton, data: np.ndarray, fps: float) -> Motion:
    T, J = data.shape[0], skeleton.num_joints
    starts, _ = _channel_columns(skeleton)
    positions = np.broadcast_to(skeleton.offsets, (T, J, 3)).copy()
    angles = np.zeros((T, J, 3))
    for j, chans in enumerate(skeleton.channels):
        r = 0
        for k, c in enumerate(chans):
            if c in POSITION_CHANNELS:
                positions[:, j, "XYZ".index(c[0])] = data[:, starts[j] + k]
            else:
                angles[:, j, r] = data[:, starts[j] + k]
                r += 1
    orders = [_full_order(chans) for chans in skeleton.channels]
    return Motion(skeleton, fps, euler_to_quat_per_joint(angles, orders), positions)


def load_bvh(path) -> Motion:
    """Read a BVH file into a Motion. Raises BVHError("path:line: ...") for anything malformed."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as err:
        raise BVHError(path, None, f"cannot read file: {err.strerror or err}") from None
    return read_bvh_text(text, path)


def _write_hierarchy(out, sk: Skeleton) -> None:
    """The HIERARCHY block, depth first with an explicit stack (no recursion limit on deep skeletons)."""
    children: list[list[int]] = [[] for _ in sk.names]
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[p].append(j)
    out.write("HIERARCHY\n")
    stack = [(0, 0, False)]
    while stack:
        j, depth, closing = stack.pop()
        pad = "  " * depth
        if closing:
            if j in sk.end_sites:
                e = " ".join(f"{v:.6f}" for v in sk.end_sites[j])
                out.write(f"{pad}  End Site\n{pad}  {{\n{pad}    OFFSET {e}\n{pad}  }}\n")
            out.write(f"{pad}}}\n")
            continue
        out.write(f"{pad}{'ROOT' if sk.parents[j] < 0 else 'JOINT'} {sk.names[j]}\n{pad}{{\n")
        out.write(f"{pad}  OFFSET {' '.join(f'{v:.6f}' for v in sk.offsets[j])}\n")
        if sk.channels[j]:
            out.write(f"{pad}  CHANNELS {len(sk.channels[j])} {' '.join(sk.channels[j])}\n")
        stack.append((j, depth, True))
        stack.extend((k, depth + 1, False) for k in reversed(children[j]))


def _depth_first(sk: Skeleton) -> list[int]:
    """Joint indices in the order ``_write_hierarchy`` writes them (the index order for a skeleton read from BVH;
    a skeleton built otherwise, e.g. SMPL's, need only have parents before children)."""
    order, stack = [], [0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(sk.children(j)))
    return order


def motion_to_channel_values(motion: Motion) -> np.ndarray:
    """(T, C) frame values in the skeleton's channel layout, joints in the order the hierarchy is written."""
    sk = motion.skeleton
    starts, total = [0] * sk.num_joints, 0
    for j in _depth_first(sk):
        starts[j], total = total, total + len(sk.channels[j])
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
    # The rotation axes in file order, then the missing ones: they carry zero angles, so any order is exact.
    axes = "".join(c[0] for c in chans if c in ROTATION_CHANNELS)
    return axes + "".join(a for a in "XYZ" if a not in axes)


def bvh_text(motion: Motion) -> str:
    out = io.StringIO()
    _write_hierarchy(out, motion.skeleton)
    out.write(f"MOTION\nFrames: {motion.num_frames}\nFrame Time: {1.0 / motion.fps:.7f}\n")
    np.savetxt(out, motion_to_channel_values(motion), fmt="%.6f", delimiter=" ")
    return out.getvalue()


def save_bvh(motion: Motion, path) -> None:
    """Write a Motion as BVH in its skeleton's channel layout (atomic)."""
    if not np.isfinite(motion.local_rotations).all() or not np.isfinite(motion.local_positions).all():
        raise BVHError(path, None, "refusing to write non-finite values")
    text = bvh_text(motion)
    try:
        write_text_atomic(path, text)
    except OSError as err:
        raise BVHError(path, None, f"cannot write file: {err.strerror or err}") from None
