"""Writing BVH: ``save_bvh(motion, path)`` (atomic), ``bvh_text`` and ``iter_bvh`` (the text in pieces), in the
skeleton's channel layout with its End Sites, the hierarchy depth first without recursion.
"""

from __future__ import annotations

import io

import numpy as np

from kinetween.data.bvh_channels import _FRAME_CHUNK, _ChannelPlan, _children
from kinetween.data.motion import Motion
from kinetween.data.skeleton import Skeleton
from kinetween.errors import BVHError, write_reason
from kinetween.fileio import atomic_open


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
