"""In-betweening and stitching on the user's own rig: the key poses go onto the model's body
(``data.retarget.rig_to_body``), the model works there, and the result comes back onto the rig with every key
pose exact on every joint (``body_to_rig`` with ``at=``). ``api.inbetween_clip`` / ``inbetween_poses`` /
``stitch`` call this when a clip is not on the model's own skeleton (or a mapping is given)."""

from __future__ import annotations

import dataclasses
import hashlib
import threading
import warnings
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinetween.data.motion import Motion
from kinetween.data.retarget import (Body, RigMapping, body_of_model, body_to_rig, check_mapping, detect_mapping,
                                     is_body_skeleton, load_mapping, make_plan, mapping_from_json, mapping_to_json,
                                     move_rig, rig_floor, rig_joints_keyed, rig_to_body)
from kinetween.data.rig_names import parse_name
from kinetween.data.skeleton import Skeleton
from kinetween.errors import RetargetError


@dataclass(frozen=True, eq=False)
class RigContext:
    """What carries motion between one rig and the model's body: the mapping, the body, the rig's reference pose
    (None: its rest pose) and its floor height (file units)."""

    mapping: RigMapping
    body: Body
    reference: Motion | None
    floor: float
    plan: object  # data.retarget.make_plan's, made once for the rig

    def to_body(self, motion: Motion) -> Motion:
        return rig_to_body(motion, self.mapping, body=self.body, floor=self.floor, plan=self.plan)[0]

    @property
    def mask(self) -> np.ndarray:
        """(B,) the body joints this rig has."""
        return self.plan.mask

    def to_rig(self, body_motion: Motion, keys: Motion, at, body_keyed: np.ndarray | None = None) -> Motion:
        """``body_keyed`` (K, B) bool: the body joints each key pose keys (partial keys; None: whole poses)."""
        key_joints = None if body_keyed is None else rig_joints_keyed(self.plan, keys.skeleton, body_keyed,
                                                                      self.body.trajectory_joint)
        return body_to_rig(body_motion, self.mapping, keys, at=at, body=self.body, floor=self.floor, plan=self.plan,
                           key_joints=key_joints)

    def move(self, clip: Motion, body_before: Motion, body_after: Motion) -> Motion:
        return move_rig(clip, body_before, body_after, self.mapping, body=self.body, floor=self.floor, plan=self.plan)

    def scale(self, motion: Motion | None = None) -> float:
        """Body units per rig unit."""
        return self.plan.scale


# A rig context is a pure function of the rig's skeleton, its clip's frames, the mapping, the reference frame, the
# floor's motion and the body; making one costs a forward kinematics of the whole clip (the limb calibration) and
# more than the rest of retargeting an in-between together (``kinetween bench --only retarget``). The last few are
# kept, under a digest of everything they are made from, so a clip in-betweened again (the server's and the
# editor's uploads, the check run before writing, a batch of jobs on one clip) reuses its own; the plan, the costly
# part, does not depend on the floor's motion, so another start frame of the same clip reuses that.
CONTEXT_CACHE_SIZE = 8
_contexts: OrderedDict = OrderedDict()
_plans: OrderedDict = OrderedDict()  # (reference, plan) by all but the floor's motion: other start frames share it
_mappings: OrderedDict = OrderedDict()
_lock = threading.Lock()


def _digest(*parts) -> bytes:
    """SHA-1 of ``parts``: numpy arrays by dtype, shape and bytes, Motions and Skeletons by their contents, anything
    else by ``repr``."""
    h = hashlib.sha1()

    def add(x):
        if isinstance(x, np.ndarray):
            h.update(f"{x.dtype.str}{x.shape}".encode())
            h.update(np.ascontiguousarray(x).data)
        elif isinstance(x, Motion):
            for y in ("motion", x.skeleton, float(x.fps), x.local_rotations, x.local_positions):
                add(y)
        elif isinstance(x, Skeleton):
            for y in ("skeleton", x.names, x.parents, x.channels, x.offsets, sorted(x.end_sites)):
                add(y)
            for j in sorted(x.end_sites):
                add(np.asarray(x.end_sites[j], dtype=np.float64))
        else:
            h.update(repr(x).encode())
    for p in parts:
        add(p)
    return h.digest()


def _cached(cache: OrderedDict, key: bytes, make):
    """``cache[key]``, made by ``make()`` when absent; the CONTEXT_CACHE_SIZE most recently used are kept."""
    with _lock:
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
    value = make()
    with _lock:
        cache[key] = value
        while len(cache) > CONTEXT_CACHE_SIZE:
            cache.popitem(last=False)
    return value


def clear_context_cache() -> None:
    """Forget the kept rig contexts and detected mappings (the next ``rig_context`` makes its own again, names
    parsed afresh: as for a rig never seen)."""
    with _lock:
        _contexts.clear()
        _plans.clear()
        _mappings.clear()
        parse_name.cache_clear()


def resolve_mapping(map, skeleton) -> RigMapping:
    """``map``: None (detect from the skeleton), a RigMapping, a mapping file's JSON object (a dict, as the
    server receives it) or the path of a mapping file."""
    if map is None:
        return _cached(_mappings, _digest(skeleton), lambda: detect_mapping(skeleton))
    if isinstance(map, dict):
        mapping = mapping_from_json(map, "map")
        check_mapping(mapping, skeleton, "map")
        return mapping
    mapping = map if isinstance(map, RigMapping) else load_mapping(map)
    check_mapping(mapping, skeleton, str(map) if isinstance(map, (str, Path)) else "map")
    return mapping


def rig_context(model, clip: Motion, map=None, reference_frame=None, floor_from: Motion | None = None,
                where: str = "clip") -> RigContext | None:
    """None when ``clip`` is on the model's own skeleton and no mapping is given; else the RigContext (the same
    one for the same inputs while it is among the last CONTEXT_CACHE_SIZE made, and the same plan for another
    ``floor_from``, as a later start frame of the clip gives: neither is ever modified).
    ``reference_frame``: a frame of ``clip`` as the rig's reference pose; ``floor_from``: the motion whose lowest
    ankle is the floor (default ``clip``)."""
    if map is None and is_body_skeleton(clip.skeleton, model.skeleton):
        if reference_frame is not None:
            warnings.warn(f"{where}: on the model's own skeleton; reference_frame {reference_frame} is not used")
        return None
    try:
        mapping = resolve_mapping(map, clip.skeleton)
    except RetargetError as err:
        raise RetargetError(f"{where}: not the model's skeleton, and it does not map onto the model's body: {err}"
                            if map is None else str(err)) from None
    if reference_frame is not None:
        if isinstance(reference_frame, bool) or not isinstance(reference_frame, (int, np.integer)) or \
                not 0 <= reference_frame < clip.num_frames:
            raise RetargetError(f"reference_frame: {reference_frame!r} is outside {where}'s frames "
                                f"0..{clip.num_frames - 1}")
        reference_frame = int(reference_frame)
    body = body_of_model(model)
    key = _digest(clip, repr(mapping_to_json(mapping)), reference_frame, body.skeleton, body.local_positions,
                  body.reference_rotations)

    def make():
        reference, plan = _cached(_plans, key, lambda: _make_plan(clip, mapping, body, reference_frame))
        floor = rig_floor(floor_from if floor_from is not None else clip, mapping, plan, body)
        return RigContext(mapping, body, reference, floor, plan)

    return _cached(_contexts, key + _digest(floor_from), make)


def _make_plan(clip: Motion, mapping: RigMapping, body: Body, reference_frame):
    reference = None if reference_frame is None else clip.slice(reference_frame, reference_frame + 1)
    plan = make_plan(clip, mapping, body=body, reference_frame=reference)
    for value in vars(plan).values():  # shared by every call that gets this plan: read-only
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return reference, plan


def path_to_body(path, ctx: RigContext, clip: Motion):
    """A RootPath in the rig's units (x, z on the model's Y-up axes) -> in the body's."""
    if path is None:
        return None
    return dataclasses.replace(path, xz=np.asarray(path.xz, dtype=np.float64) * ctx.scale(clip))


def stitch_on_rig(model, clips: list[Motion], ctx: RigContext, **kwargs) -> Motion:
    """``sampling.stitch.stitch`` for clips of one rig: each clip onto the body, stitched there, and back, with
    every frame of every clip exact on every joint (B and the clips after it moved only by their placement)."""
    from kinetween.sampling.stitch import stitch

    names = clips[0].skeleton.names
    for i, c in enumerate(clips[1:], start=2):
        if c.skeleton.names != names or c.skeleton.parents != clips[0].skeleton.parents:
            raise RetargetError(f"clip {i}: not on the same rig as clip 1 (stitch clips of one skeleton)")
    bodies = [ctx.to_body(c) for c in clips]
    out = stitch(model, bodies, **kwargs)
    transition = kwargs["transition"]
    keys_rot, keys_pos, at, start = [], [], [], 0
    for c, b in zip(clips, bodies):
        placed = out.slice(start, start + b.num_frames)
        rig = ctx.move(c, b, placed)
        keys_rot.append(rig.local_rotations)
        keys_pos.append(rig.local_positions)
        at += list(range(start, start + c.num_frames))
        start += c.num_frames + transition
    keys = Motion(clips[0].skeleton, clips[0].fps, np.concatenate(keys_rot), np.concatenate(keys_pos))
    return ctx.to_rig(out, keys, at)
