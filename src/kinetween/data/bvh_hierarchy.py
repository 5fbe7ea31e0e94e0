"""The HIERARCHY block of a BVH file: its whitespace-separated tokens with their line numbers (``_Tokens``, read
lazily), parsed iteratively into a Skeleton (``_parse_hierarchy``: joints, offsets, channels, End Sites), each
problem a ``BVHError`` naming the line. The reader (``bvh.py``) calls it; ``_show`` quotes a token in messages.
"""

from __future__ import annotations

import math
import re

import numpy as np

from kinetween.data.skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Skeleton
from kinetween.errors import BVHError
from kinetween.fileio import MAX_DEPTH, MAX_JOINTS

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
