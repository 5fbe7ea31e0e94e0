"""The joint correspondence of a rig onto the model's body: ``RigMapping``, found from names and hierarchy
(``detect_mapping``) or read from a JSON file that overrides it (``load_mapping`` / ``save_mapping``), and checked
against a rig (``check_mapping``). The motion itself is moved by ``retarget.py``, which re-exports these."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from kinetween.data.body import BODY_JOINTS
from kinetween.data.rig_names import find_body_parts, rest_positions
from kinetween.data.skeleton import Skeleton
from kinetween.errors import RetargetError, quote

MAPPING_FORMAT = "kinetween-rig-mapping"
MAPPING_VERSION = 1


@dataclass(frozen=True)
class RigMapping:
    """``body``: (body joint, rig joints in parent order) pairs in the body's joint order; body joints the rig
    lacks are absent. ``rig_joints``: every joint of the rig it was made for. ``notes``: what was doubtful."""

    rig_joints: tuple[str, ...]
    body: tuple[tuple[str, tuple[str, ...]], ...]
    notes: tuple[str, ...] = ()

    @property
    def groups(self) -> dict[str, tuple[str, ...]]:
        return dict(self.body)

    @property
    def unmapped(self) -> tuple[str, ...]:
        used = {n for _, g in self.body for n in g}
        return tuple(n for n in self.rig_joints if n not in used)

    @property
    def missing(self) -> tuple[str, ...]:
        """Body joints the rig has no joint for (the root above the hips is always absent: it is static)."""
        have = self.groups
        return tuple(b for b in BODY_JOINTS[1:] if b not in have)


def detect_mapping(skeleton: Skeleton) -> RigMapping:
    """The mapping of a rig onto the body, found from its joint names and hierarchy (``rig_names``)."""
    groups, notes = find_body_parts(skeleton)
    return RigMapping(tuple(skeleton.names), tuple(groups.items()), tuple(notes))


def is_body_skeleton(skeleton: Skeleton, body_skeleton: Skeleton, max_turn_deg: float = 5.0,
                     max_stretch: float = 0.05) -> bool:
    """Whether a rig is the body's own skeleton, so no retargeting is needed: the same names and hierarchy, and
    every bone along the body's in the rest pose (within ``max_turn_deg``) and of its length (within
    ``max_stretch``). A rig with the training skeleton's names but other bone axes (re-exported with bones along
    Y, an A-pose rest) means other things by the same rotations, and one in other units or proportions (metres, a
    taller character) needs its root scaled: both are retargeted. The root and its children (whose offsets only
    place the animated hips) are not compared; bones of zero length must be so in both. The training data's own
    clips agree to 1e-6 degrees and 1e-6 of each length."""
    if skeleton.names != body_skeleton.names or skeleton.parents != body_skeleton.parents:
        return False
    parents = skeleton.parents
    deep = [j for j, p in enumerate(parents) if p >= 0 and parents[p] >= 0]
    a, b = skeleton.offsets[deep], body_skeleton.offsets[deep]
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    la, lb = na > 1e-6 * max(na.max(initial=0.0), 1e-12), nb > 1e-6 * max(nb.max(initial=0.0), 1e-12)
    if np.any(la != lb):
        return False
    cos = (a[la] * b[la]).sum(axis=1) / (na[la] * nb[la])
    return bool(np.all(cos >= np.cos(np.radians(max_turn_deg))) and np.all(np.abs(na[la] / nb[la] - 1) <= max_stretch))


def mapping_to_json(mapping: RigMapping) -> dict:
    return {"format": MAPPING_FORMAT, "version": MAPPING_VERSION, "rig_joints": list(mapping.rig_joints),
            "body": {b: list(g) for b, g in mapping.body}, "unmapped": list(mapping.unmapped),
            "notes": list(mapping.notes)}


def mapping_from_json(d, where="mapping") -> RigMapping:
    """A mapping's JSON form -> RigMapping, checked: format, version, body joint names, rig joint names."""
    if not isinstance(d, dict) or d.get("format") != MAPPING_FORMAT:
        raise RetargetError(f"{where}: not a kinetween rig mapping (expected \"format\": \"{MAPPING_FORMAT}\")")
    if d.get("version") != MAPPING_VERSION:
        raise RetargetError(f"{where}: mapping version {d.get('version')!r}; this kinetween reads {MAPPING_VERSION}")
    rig, body = d.get("rig_joints"), d.get("body")
    if not isinstance(rig, list) or not all(isinstance(n, str) for n in rig) or not isinstance(body, dict):
        raise RetargetError(f"{where}: expected \"rig_joints\" (a list of names) and \"body\" (an object)")
    pairs = []
    for b in BODY_JOINTS:
        if b not in body:
            continue
        g = body[b]
        if not isinstance(g, list) or not g or not all(isinstance(n, str) for n in g):
            raise RetargetError(f"{where}: body joint {b}: expected a non-empty list of rig joint names")
        bad = [n for n in g if n not in rig]
        if bad:
            raise RetargetError(f"{where}: body joint {b}: {quote(bad[0])} is not a joint of the rig")
        pairs.append((b, tuple(g)))
    unknown = sorted(set(body) - set(BODY_JOINTS))
    if unknown:
        raise RetargetError(f"{where}: {quote(unknown[0])} is not a body joint (expected one of "
                            f"{', '.join(BODY_JOINTS[1:])})")
    seen: dict[str, str] = {}
    for b, g in pairs:
        for n in g:
            if n in seen:
                raise RetargetError(f"{where}: rig joint {quote(n)} is mapped to both {seen[n]} and {b}")
            seen[n] = b
    notes = d.get("notes", [])
    return RigMapping(tuple(rig), tuple(pairs), tuple(str(n) for n in notes) if isinstance(notes, list) else ())


def save_mapping(mapping: RigMapping, path) -> None:
    """The mapping as versioned JSON, written atomically (an edited copy overrides detection: ``load_mapping``)."""
    from kinetween.fileio import write_text_atomic

    write_text_atomic(path, json.dumps(mapping_to_json(mapping), indent=1) + "\n")


def load_mapping(path) -> RigMapping:
    from kinetween.fileio import MAX_JSON_BYTES, read_bytes_limited

    try:
        d = json.loads(read_bytes_limited(path, MAX_JSON_BYTES, "mapping").decode("utf-8"))
    except OSError as err:
        raise RetargetError(f"{path}: cannot read the mapping ({err.strerror or err})") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        raise RetargetError(f"{path}: not a JSON rig mapping ({str(err)[:200]})") from None
    return mapping_from_json(d, str(path))


def check_mapping(mapping: RigMapping, skeleton: Skeleton, where="mapping") -> None:
    """RetargetError when a mapping does not fit a rig: a joint it names is missing, a chain is not in parent
    order, or a required part (hips, legs, arms, head) is unmapped."""
    names = set(skeleton.names)
    for b, g in mapping.body:
        for n in g:
            if n not in names:
                raise RetargetError(f"{where}: body joint {b}: rig joint {quote(n)} is not in the clip's skeleton")
    for b in ("Hips", "UpperLeg_L", "LowerLeg_L", "Foot_L", "UpperLeg_R", "LowerLeg_R", "Foot_R", "UpperArm_L",
              "LowerArm_L", "UpperArm_R", "LowerArm_R", "Head"):
        if b not in mapping.groups:
            raise RetargetError(f"{where}: body joint {b} is not mapped (a rig needs hips, legs, arms and a head)")
    for b, g in mapping.body:
        chain = _chain(skeleton, g)
        if not chain:
            raise RetargetError(f"{where}: body joint {b}: {quote(g[0])} ... is not a chain in parent order")


def _chain(skeleton: Skeleton, group) -> list[int]:
    """The group's joints that form its chain (each the parent of the next, from the first); the rest are twist
    bones hanging off it. [] when the group's second joint does not hang below its first."""
    idx = [skeleton.index(n) for n in group]
    chain = [idx[0]]
    for j in idx[1:]:
        if skeleton.parents[j] == chain[-1] and not _side_leaf(skeleton, j):
            chain.append(j)
        elif not _below(skeleton, j, idx[0]):
            return []
    return chain


def _side_leaf(skeleton: Skeleton, j: int) -> bool:
    """A leaf beside the limb (a twist bone off the upper arm or forearm, as Unreal's ``lowerarm_twist_01_l``): no
    children, and its parent has another child the limb goes on through. Such a bone never carries the body
    joint's rotation: the limb's own joint, which the rest hangs from, does."""
    return not skeleton.children(j) and len(skeleton.children(skeleton.parents[j])) > 1


def _below(skeleton: Skeleton, j: int, top: int) -> bool:
    while j >= 0:
        if j == top:
            return True
        j = skeleton.parents[j]
    return False


def standing_height(skeleton: Skeleton, up: np.ndarray | None = None) -> float:
    """The rest pose's extent along its up axis (joints and End Sites), in the file's units."""
    pos = rest_positions(skeleton)
    pts = np.concatenate([pos] + [pos[j][None] + o[None] for j, o in skeleton.end_sites.items()])
    if up is None:
        return float(np.ptp(pts, axis=0).max())
    return float(np.ptp(pts @ up))


def units_of(height: float) -> str:
    """A standing height in file units -> the units it suggests."""
    for lo, hi, name in ((1.0, 2.5, "metres"), (100, 250, "centimetres"), (20, 45, "CMU units (about 5.6 cm)"),
                         (39, 99, "inches"), (1000, 2500, "millimetres")):
        if lo <= height <= hi:
            return name
    return f"unknown units (standing height {height:g})"
