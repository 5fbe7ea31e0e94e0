"""BVH channels <-> a Motion's rotations and positions: where each joint's channels sit in a frame line, the
Euler angles of any rotation order per joint to quaternions and back, and the position channels (which replace
the offset) for reading (``_frames_to_motion``) and writing (``_ChannelPlan``).
"""

from __future__ import annotations

import numpy as np

from kinetween.data.motion import Motion
from kinetween.data.rotations import quat_to_euler
from kinetween.data.skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Skeleton


def _channel_columns(skeleton: Skeleton):
    """Start column of each joint's channels in a frame line, and the total count."""
    starts, total = [], 0
    for chans in skeleton.channels:
        starts.append(total)
        total += len(chans)
    return starts, total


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


def _children(sk: Skeleton) -> list[list[int]]:
    children: list[list[int]] = [[] for _ in sk.names]
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[p].append(j)
    return children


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


def _full_order(chans) -> str:
    # The rotation axes in file order, then the missing ones: they carry zero angles, so any order is exact.
    axes = "".join(c[0] for c in chans if c in ROTATION_CHANNELS)
    return axes + "".join(a for a in "XYZ" if a not in axes)
