"""The skeleton: joint names, hierarchy, rest offsets and each joint's BVH channel layout, and its JSON form."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kinetween.errors import quote

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_KNOWN_CHANNELS = frozenset(POSITION_CHANNELS + ROTATION_CHANNELS)


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy. Parents come before children (``parents[j] < j``; the root has -1).

    ``offsets`` (J, 3) are the rest translations from the parent in the file's units; ``channels`` keep each
    joint's BVH channel layout so that a file can be written back as it was read; ``end_sites`` maps a joint
    index to the offset of its End Site.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        """The structure every reader relies on (a BVH file, a dataset's or a checkpoint's JSON): ValueError
        naming the part that is wrong."""
        J = len(self.names)
        if J < 1 or len(self.parents) != J or len(self.channels) != J or np.shape(self.offsets) != (J, 3):
            raise ValueError("skeleton: names, parents, channels and offsets (J, 3) must agree in length, J >= 1")
        if len(set(self.names)) != J:
            raise ValueError("skeleton.names: joint names must be distinct")
        for j, p in enumerate(self.parents):
            if not (p < j and (p >= 0 or j == 0)):
                raise ValueError(f"skeleton.parents: joint {quote(self.names[j])} has parent {p}; parents must "
                                 f"precede children (-1 for the root)")
        for j, c in enumerate(self.channels):
            if not set(c) <= _KNOWN_CHANNELS or len(set(c)) != len(c):
                raise ValueError(f"skeleton.channels: joint {quote(self.names[j])} has unknown or repeated BVH "
                                 f"channels")
        offsets = np.asarray(self.offsets, dtype=np.float64)
        if not np.isfinite(offsets).all():
            raise ValueError("skeleton.offsets: not finite")
        for j, o in self.end_sites.items():
            if not 0 <= j < J or np.shape(o) != (3,) or not np.isfinite(o).all():
                raise ValueError(f"skeleton.end_sites: {repr(j)[:40]} is not a joint index with a finite (3,) offset")
        object.__setattr__(self, "offsets", offsets)

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def rotation_order(self, j: int) -> str:
        """The joint's Euler order as BVH lists it, e.g. "ZXY"; "ZXY" for joints without rotation channels."""
        order = "".join(c[0] for c in self.channels[j] if c in ROTATION_CHANNELS)
        return order if len(order) == 3 else "ZXY"

    def children(self, j: int) -> list[int]:
        return [k for k, p in enumerate(self.parents) if p == j]

    def same_layout(self, other: "Skeleton", atol: float = 0.1) -> list[str]:
        """Differences with another skeleton (joint names, hierarchy, offsets) as readable strings; [] if none."""
        if self.names != other.names:
            a, b = set(self.names), set(other.names)
            missing, extra = sorted(a - b), sorted(b - a)
            if missing or extra:
                return [f"joints missing: {missing}" if missing else "", f"extra joints: {extra}" if extra else ""]
            return ["joint order differs"]
        diffs = [f"parent of {n}" for n, p, q in zip(self.names, self.parents, other.parents) if p != q]
        far = np.abs(self.offsets - other.offsets).max(axis=1) > atol
        diffs += [f"offset of {self.names[j]}" for j in np.flatnonzero(far)]
        return diffs


def skeleton_to_json(sk: Skeleton) -> dict:
    return {"names": list(sk.names), "parents": list(sk.parents), "offsets": sk.offsets.tolist(),
            "channels": [list(c) for c in sk.channels],
            "end_sites": {str(j): np.asarray(o, dtype=float).tolist() for j, o in sorted(sk.end_sites.items())}}


def skeleton_from_json(d: dict) -> Skeleton:
    return Skeleton(tuple(d["names"]), tuple(int(p) for p in d["parents"]), np.asarray(d["offsets"], dtype=np.float64),
                    tuple(tuple(c) for c in d["channels"]),
                    {int(j): np.asarray(o, dtype=np.float64) for j, o in d.get("end_sites", {}).items()})
