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
from kinetween.errors import BVHError, write_reason
from kinetween.fileio import (MAX_DEPTH, MAX_FPS, MAX_JOINT_FRAMES, MAX_JOINTS, MIN_FPS,
                              atomic_open, open_regular)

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
    limit on deep hierarchies; linear in the number of joints). Leaves the stream just after the root's closing
    brace. At most ``MAX_JOINTS`` joints nested at most ``MAX_DEPTH`` deep."""
    path = ts.path
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    seen: set[str] = set()

    def open_joint(parent: int, depth: int) -> int:
        name, ln = ts.take(what="a joint name")
        if name in ("{", "}"):
            raise BVHError(path, ln, "joint without a name")
        if name in seen:
            raise BVHError(path, ln, f"duplicate joint name {_show(name)}")
        if len(names) >= MAX_JOINTS:
            raise BVHError(path, ln, f"more than {MAX_JOINTS} joints; kinetween reads skeletons up to that size")
        if depth > MAX_DEPTH:
            raise BVHError(path, ln, f"the hierarchy is nested more than {MAX_DEPTH} deep; kinetween reads "
                                     "hierarchies up to that depth")
        ts.take("{")
        ts.take("OFFSET")
        offsets.append([ts.number(f"OFFSET of {_show(name)}") for _ in range(3)])
        names.append(name)
        seen.add(name)
        parents.append(parent)
        chans: tuple[str, ...] = ()
        nxt = ts.peek()
        if nxt is not None and nxt[0].upper() == "CHANNELS":
            ts.take()
            n_tok, n_ln = ts.take(what="a channel count")
            if not _COUNT_RE.match(n_tok):
                raise BVHError(path, n_ln, f"CHANNELS of {_show(name)}: expected a count, got {_show(n_tok)}")
            if int(n_tok) > len(KNOWN_CHANNELS):
                raise BVHError(path, n_ln, f"CHANNELS of {_show(name)}: {_show(n_tok)} channels, at most "
                                           f"{len(KNOWN_CHANNELS)} exist")
            raw = [ts.take(what="a channel name") for _ in range(int(n_tok))]
            chans = tuple(_channel_name(c) for c, _ in raw)
            for c, (tok, c_ln) in zip(chans, raw):
                if c not in KNOWN_CHANNELS:
                    raise BVHError(path, c_ln, f"unknown channel {_show(tok)} on joint {_show(name)}")
            if len(set(chans)) != len(chans):
                raise BVHError(path, n_ln, f"repeated channel on joint {_show(name)}")
        channels.append(chans)
        return len(names) - 1

    first = ts.peek()
    if first is None or first[0].upper() != "HIERARCHY":
        raise BVHError(path, first[1] if first else 1,
                       "missing HIERARCHY" + (f" (the file starts with {_show(first[0])})" if first else ""))
    ts.take()
    ts.take("ROOT")
    stack = [open_joint(-1, 1)]
    while stack:
        tok, ln = ts.take(what="JOINT, End Site or '}' (a brace is not closed)")
        key = tok.upper()
        if key == "}":
            stack.pop()
        elif key == "JOINT":
            stack.append(open_joint(stack[-1], len(stack) + 1))
        elif key == "END":
            j = stack[-1]
            ts.take("Site")
            if j in end_sites:
                raise BVHError(path, ln, f"second End Site in joint {_show(names[j])}")
            ts.take("{")
            ts.take("OFFSET")
            end_sites[j] = np.array([ts.number(f"End Site OFFSET of {_show(names[j])}") for _ in range(3)])
            ts.take("}")
        else:
            raise BVHError(path, ln, f"unexpected {_show(tok)} in joint {_show(names[stack[-1]])}")
    return Skeleton(tuple(names), tuple(parents), np.array(offsets, dtype=np.float64), tuple(channels), end_sites)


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


_MOTION_RE = re.compile(rb"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE | re.IGNORECASE)
HEADER_LIMIT = 16 << 20  # bytes before the MOTION line (a 10,000-joint hierarchy takes about 2 MB)
_BLOCK = 4 << 20  # frame lines are parsed in blocks of about this many bytes
_TRAILER = 1 << 20  # after the declared frames, this much is looked at for more frame lines
_BOM = b"\xef\xbb\xbf"


class _Lines:
    """Lines of a byte stream read in bounded blocks; ``lineno`` is the number of the last line returned."""

    def __init__(self, f, initial: bytes, lineno: int):
        self.f, self.buf, self.pos, self.lineno = f, initial, 0, lineno
        self.eof = f is None

    def _more(self, size: int = _BLOCK) -> bool:
        if self.eof:
            return False
        data = self.f.read(size)
        if not data:
            self.eof = True
            return False
        self.buf = self.buf[self.pos:] + data
        self.pos = 0
        return True

    def last_line(self) -> int:
        """At the end of the stream: the number of the file's last line (a final newline starts no other)."""
        return max(1, self.lineno)

    def readline(self, limit: int) -> bytes | None:
        """The next line without its newline (None at the end); a line longer than ``limit`` raises ValueError."""
        while True:
            nl = self.buf.find(b"\n", self.pos)
            if nl >= 0:
                if nl - self.pos > limit:
                    raise ValueError
                line, self.pos = self.buf[self.pos:nl], nl + 1
                self.lineno += 1
                return line
            if len(self.buf) - self.pos > limit:
                raise ValueError
            if not self._more():
                if self.pos >= len(self.buf):
                    return None
                line, self.pos = self.buf[self.pos:], len(self.buf)
                self.lineno += 1
                return line

    def block(self, size: int, limit: int) -> bytes | None:
        """About ``size`` bytes of whole lines (with their newlines; the file's last line may lack one), None at the
        end; a line longer than ``limit`` raises ValueError. ``lineno`` is left to the caller."""
        while len(self.buf) - self.pos < size and self._more(max(size, _BLOCK)):
            pass
        if self.pos >= len(self.buf):
            return None
        end = self.buf.rfind(b"\n", self.pos, self.pos + size)
        if end < 0:  # no newline within size: one long line
            end = self.buf.find(b"\n", self.pos)
            while end < 0 and len(self.buf) - self.pos <= limit and self._more(max(size, _BLOCK)):
                end = self.buf.find(b"\n", self.pos)
            if end < 0:
                end = len(self.buf) - 1  # (the file's last line, without a newline)
            if end - self.pos > limit:
                raise ValueError
        out, self.pos = self.buf[self.pos:end + 1], end + 1
        return out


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


def _read_frames(lines: _Lines, path, time_line: int, num_channels: int, num_frames: int) -> np.ndarray:
    """The (T, C) frame values after the ``Frame Time`` line, read block by block and no further than the declared
    frames (then a bounded look for more). Each block goes through numpy's C loadtxt; a block it rejects is
    walked line by line with Python's float() to name the first bad line (and to read the few spellings numpy
    rejects and Python accepts, such as "1_0")."""
    data = np.empty((num_frames, num_channels))
    row, last = 0, time_line
    lines.lineno = time_line
    line_limit = max(1 << 20, 64 * num_channels)
    looked = 0
    while True:
        try:
            block = lines.block(_BLOCK if row < num_frames else min(_BLOCK, _TRAILER), line_limit)
        except ValueError:
            if row >= num_frames:
                raise BVHError(path, lines.lineno + 1, f"more frame lines than the {num_frames} declared") from None
            raise BVHError(path, lines.lineno + 1, f"frame {row}: line longer than {line_limit} bytes (expected "
                                                   f"{num_channels} channel values)") from None
        if block is None:
            break
        first = lines.lineno + 1
        lines.lineno += block.count(b"\n") + (0 if block.endswith(b"\n") else 1)
        text = block.decode("utf-8", errors="replace")
        if row >= num_frames:  # past the declared frames: only whitespace may follow
            if text.strip():
                _walk(path, text, first, num_channels, num_frames, data, row)  # raises "more frame lines"
            looked += len(block)
            if looked >= _TRAILER:
                break  # a long run of blank lines: stop reading there
            continue
        rows = [ln for ln in text.split("\n") if ln.strip()]
        values = None
        if rows and len(rows) <= num_frames - row:
            try:
                values = np.loadtxt(rows, ndmin=2, comments=None, dtype=np.float64)
            except ValueError:
                values = None
            if values is not None and (values.shape != (len(rows), num_channels) or not np.isfinite(values).all()):
                values = None
        if values is not None:
            data[row:row + len(rows)] = values
            row += len(rows)
            last = _last_nonblank(text, first)
        elif rows:
            row, last = _walk(path, text, first, num_channels, num_frames, data, row)
    if row < num_frames:
        raise BVHError(path, last, f"truncated MOTION: {num_frames} frames declared, {row} found")
    return data


def _last_nonblank(text: str, first: int) -> int:
    lines = text.split("\n")
    for i in range(len(lines) - 1, -1, -1):
        if lines[i].strip():
            return first + i
    return first - 1


def _walk(path, text: str, first: int, num_channels: int, num_frames: int, data: np.ndarray, row: int):
    """Frame lines one by one with Python's float(): raises BVHError at the first bad line, else stores the rows
    from ``row`` on and returns (next row, number of the last non-blank line)."""
    last = first - 1
    for i, line in enumerate(text.split("\n")):
        values = line.split()
        if not values:
            continue
        lineno = last = first + i
        if row >= num_frames:
            raise BVHError(path, lineno, f"more frame lines than the {num_frames} declared")
        if len(values) != num_channels:
            raise BVHError(path, lineno, f"frame {row}: expected {num_channels} channel values, got {len(values)}")
        out = data[row]
        for k, v in enumerate(values):
            try:
                x = float(v)
            except ValueError:
                raise BVHError(path, lineno, f"frame {row}: {_show(v)} is not a number") from None
            if not math.isfinite(x):
                raise BVHError(path, lineno, f"frame {row}: value {_show(v)} is not finite")
            out[k] = x
        row += 1
    return row, last


def _last_line(text: str) -> int:
    """Number of the last line (a final newline does not start another)."""
    return max(1, text.count("\n") + (0 if text.endswith("\n") else 1))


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


_FRAME_CHUNK = 8192  # frames converted (and written) at a time, so that temporaries stay small


def _frames_to_motion(skeleton: Skeleton, data: np.ndarray, fps: float) -> Motion:
    T, J = data.shape[0], skeleton.num_joints
    starts, _ = _channel_columns(skeleton)
    pos_j, pos_axis, pos_col, rot_j, rot_slot, rot_col = [], [], [], [], [], []
    for j, chans in enumerate(skeleton.channels):
        r = 0
        for k, c in enumerate(chans):
            if c in POSITION_CHANNELS:
                pos_j.append(j), pos_axis.append("XYZ".index(c[0])), pos_col.append(starts[j] + k)
            else:
                rot_j.append(j), rot_slot.append(r), rot_col.append(starts[j] + k)
                r += 1
    orders = [_full_order(chans) for chans in skeleton.channels]
    positions = np.empty((T, J, 3))
    rotations = np.empty((T, J, 4))
    for a in range(0, T, _FRAME_CHUNK):
        d = data[a:a + _FRAME_CHUNK]
        pos = np.broadcast_to(skeleton.offsets, (len(d), J, 3)).copy()
        pos[:, pos_j, pos_axis] = d[:, pos_col]
        angles = np.zeros((len(d), J, 3))
        angles[:, rot_j, rot_slot] = d[:, rot_col]
        positions[a:a + len(d)] = pos
        rotations[a:a + len(d)] = euler_to_quat_per_joint(angles, orders)
    return Motion(skeleton, fps, rotations, positions)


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


def _children(sk: Skeleton) -> list[list[int]]:
    children: list[list[int]] = [[] for _ in sk.names]
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[p].append(j)
    return children


def _write_hierarchy(out, sk: Skeleton) -> None:
    """The HIERARCHY block, depth first with an explicit stack (no recursion limit on deep skeletons)."""
    children = _children(sk)
    out.write("HIERARCHY\n")
    stack = [(0, 0, False)]
    while stack:
        j, depth, closing = stack.pop()
        pad = "  " * min(depth, 32)  # (indentation is cosmetic; a 4000-deep chain must not write gigabytes of it)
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
    children = _children(sk)
    order, stack = [], [0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    return order


class _ChannelPlan:
    """Where each joint's channel values go in a frame line (joints in the order the hierarchy is written)."""

    def __init__(self, sk: Skeleton):
        starts, total = [0] * sk.num_joints, 0
        for j in _depth_first(sk):
            starts[j], total = total, total + len(sk.channels[j])
        self.total = total
        self.by_order: dict[str, list[int]] = {}
        for j in range(sk.num_joints):
            if any(c in ROTATION_CHANNELS for c in sk.channels[j]):
                self.by_order.setdefault(_full_order(sk.channels[j]), []).append(j)
        self.pos, self.rot = [], []  # (column, joint, axis / angle slot)
        for j, chans in enumerate(sk.channels):
            r = 0
            for k, c in enumerate(chans):
                if c in POSITION_CHANNELS:
                    self.pos.append((starts[j] + k, j, "XYZ".index(c[0])))
                else:
                    self.rot.append((starts[j] + k, j, r))
                    r += 1

    def values(self, rotations: np.ndarray, positions: np.ndarray) -> np.ndarray:
        T, J = rotations.shape[:2]
        data = np.zeros((T, self.total))
        angles = np.zeros((T, J, 3))
        for order, idx in self.by_order.items():
            angles[:, idx] = quat_to_euler(rotations[:, idx], order)
        if self.pos:
            col, j, ax = (list(x) for x in zip(*self.pos))
            data[:, col] = positions[:, j, ax]
        if self.rot:
            col, j, slot = (list(x) for x in zip(*self.rot))
            data[:, col] = angles[:, j, slot]
        return data


def motion_to_channel_values(motion: Motion) -> np.ndarray:
    """(T, C) frame values in the skeleton's channel layout, joints in the order the hierarchy is written."""
    return _ChannelPlan(motion.skeleton).values(motion.local_rotations, motion.local_positions)


def _full_order(chans) -> str:
    # The rotation axes in file order, then the missing ones: they carry zero angles, so any order is exact.
    axes = "".join(c[0] for c in chans if c in ROTATION_CHANNELS)
    return axes + "".join(a for a in "XYZ" if a not in axes)


def _write_bvh(out, motion: Motion) -> None:
    """The file, frame values written a chunk of frames at a time (no whole-file string in memory)."""
    for piece in iter_bvh(motion):
        out.write(piece)


def iter_bvh(motion: Motion):
    """The BVH text of ``motion`` in pieces: the hierarchy, then chunks of frames (``"".join`` is ``bvh_text``)."""
    out = io.StringIO()
    _write_hierarchy(out, motion.skeleton)
    out.write(f"MOTION\nFrames: {motion.num_frames}\nFrame Time: {1.0 / motion.fps:.7f}\n")
    yield out.getvalue()
    plan = _ChannelPlan(motion.skeleton)
    for a in range(0, motion.num_frames, _FRAME_CHUNK):
        values = plan.values(motion.local_rotations[a:a + _FRAME_CHUNK], motion.local_positions[a:a + _FRAME_CHUNK])
        out = io.StringIO()
        np.savetxt(out, values, fmt="%.6f", delimiter=" ")
        yield out.getvalue()


def bvh_text(motion: Motion) -> str:
    out = io.StringIO()
    _write_bvh(out, motion)
    return out.getvalue()


def save_bvh(motion: Motion, path) -> None:
    """Write a Motion as BVH in its skeleton's channel layout (atomic: the file appears complete or not at all).
    Raises BVHError for non-finite values or a file that cannot be written (a full disk included)."""
    if not np.isfinite(motion.local_rotations).all() or not np.isfinite(motion.local_positions).all():
        raise BVHError(path, None, "refusing to write non-finite values")
    try:
        with atomic_open(path, "w", encoding="utf-8") as f:
            _write_bvh(f, motion)
    except OSError as err:
        raise BVHError(path, None, f"cannot write file: {write_reason(err)}") from None
