"""The MOTION block's frame lines: read in bounded blocks (``_Lines``) and parsed to a (T, C) array of channel
values (``_read_frames``), each block in one vectorised pass, or line by line (``_walk``) where that pass finds a
problem, so that the first bad line is the one named. The reader (``bvh.py``) calls it.
"""

from __future__ import annotations

import math

import numpy as np

from kinetween.data.bvh_hierarchy import _show
from kinetween.errors import BVHError

_BLOCK = 4 << 20  # frame lines are parsed in blocks of about this many bytes
_TRAILER = 1 << 20  # after the declared frames, this much is looked at for more frame lines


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
