"""The API's in-between and stitch calls on clips and poses: ``inbetween_clip``, ``inbetween_poses`` and
``stitch`` check their inputs, then run ``sampling`` on the model's body or, for a clip of another rig, retargeted
onto the body and back (``sampling.on_rig``); ``inbetween`` is ``sampling.inbetween.inbetween`` unchecked.
``kinetween.api`` re-exports them; its ``run_inbetween`` (the request path) calls the first two."""

from __future__ import annotations

import numpy as np

from kinetween.checks import check_request, check_values, resample
from kinetween.config import MAX_OUTPUT_FRAMES, check_seed
from kinetween.constraint_inputs import _anchored, _constraints, _joint_frames
from kinetween.data.motion import Motion
from kinetween.errors import KeyframeError
from kinetween.fileio import MAX_JOINT_FRAMES
from kinetween.motion_files import _as_motion


def inbetween_clip(model, clip, keyframes, *, start_frame: int = 0, map=None, reference_frame: int | None = None,
                   **kwargs) -> list[Motion]:
    """Key poses taken from ``clip`` (resampled to the model's fps from source frame ``start_frame``) at the
    output frames ``keyframes``; the clip need only reach the last key frame.

    Constraints (all optional, see ``sampling.inbetween.inbetween``): ``joints`` — {output frame: "legs,root"}
    or a (len(keyframes), J) bool mask: the joints each key pose constrains (others generated); ``path`` — a
    RootPath, a ``frame, x, z[, yaw]`` CSV file or those rows as a list (``path_from_rows``); ``path_from`` — a
    clip whose root path (and facing, unless ``path_facing=False``) is followed from output frame 0; ``fix_feet``
    — lock planted feet.

    A clip on another rig (or with ``map``: a mapping file or RigMapping) is retargeted onto the model's body and
    back (``sampling.on_rig``): the output is on the clip's rig, every key pose exact on every joint;
    ``reference_frame``: a frame of the clip as the rig's reference pose (default its rest pose)."""
    where = str(clip) if not isinstance(clip, Motion) else "clip"
    clip = _as_motion(clip)
    keys = [int(k) for k in keyframes]  # validated once, by inbetween(); here only what indexing the clip needs
    if not keys:
        raise KeyframeError("keyframes: no key frame given", param="keyframes")
    given, keys = keys, _joint_frames(kwargs, keys)
    check_request(keys, kwargs.get("length"), kwargs.get("num_samples", 1))
    kwargs = _constraints(model, keys, kwargs)
    if isinstance(start_frame, bool) or not isinstance(start_frame, (int, np.integer)) \
            or not 0 <= start_frame < clip.num_frames:
        raise KeyframeError(f"start_frame: {start_frame!r} is outside the clip's 0..{clip.num_frames - 1}", param="start_frame")
    check_values(clip, where, slice(int(start_frame), None))
    source = resample(clip.slice(int(start_frame)), model.fps, "fps", source=where)
    length = kwargs.get("length")
    late = [f for f in keys[len(given):] if f >= source.num_frames]
    if late:
        raise KeyframeError(f"joints: frame {late[0]} is not a key frame and past the end of the clip "
                            f"({source.num_frames} frames at {model.fps:g} fps), so it has no pose to key",
                            param="joints")
    if min(keys) >= 0 and source.num_frames <= max(keys) < (length or max(keys) + 1):
        raise KeyframeError(f"keyframes: frame {max(keys)} is past the end of the clip ({source.num_frames} frames "
                            f"at {model.fps:g} fps from source frame {start_frame})", param="keyframes")
    take = np.clip(keys, 0, source.num_frames - 1)
    poses = Motion(source.skeleton, model.fps, source.local_rotations[take], source.local_positions[take])
    from kinetween.sampling.on_rig import rig_context

    rig = rig_context(model, clip, map, reference_frame, floor_from=source, where=where)
    return _inbetween_on(model, rig, poses, keys, source, kwargs)


def _inbetween_on(model, rig, poses: Motion, keys, floor_clip: Motion, kwargs) -> list[Motion]:
    """``inbetween`` on the model's body, and back onto the rig when ``rig`` (a RigContext) is given."""
    from kinetween.sampling.inbetween import inbetween

    if rig is None:
        return inbetween(model, poses, keys, **_anchored(model, kwargs, poses, keys))
    from kinetween.sampling.on_rig import path_to_body

    if kwargs.get("path") is not None:  # in the rig's units: onto the body's, then anchored at the body's keys
        kwargs = dict(kwargs, path=path_to_body(kwargs["path"], rig, floor_clip))
    body = rig.to_body(poses)
    outs = inbetween(model, body, keys, **_anchored(model, kwargs, body, keys))
    keyed = _body_keyed(model, keys, kwargs.get("joints"))
    return [rig.to_rig(o, poses, keys, keyed) for o in outs]


def _body_keyed(model, keys, joints) -> np.ndarray | None:
    """(K, B) the body joints each key pose keys (``joints`` as ``inbetween`` takes it), or None (whole poses). A
    joint outside the features (a static one) goes with its parent."""
    if joints is None:
        return None
    from kinetween.sampling.partial_keys import feature_joint_mask, key_feature_mask

    sk, layout = model.skeleton, model.layout
    dims = key_feature_mask(sk, layout, keys, joints)
    keyed = feature_joint_mask(dims, sk, layout) | dims.all(axis=1)[:, None]
    moving = set(layout.feature_joints)
    for j, p in enumerate(sk.parents):  # parents come first
        if j not in moving and p >= 0:
            keyed[:, j] |= keyed[:, p]
    return keyed


def inbetween_poses(model, poses, at, *, map=None, reference_frame: int | None = None, rig_from: Motion | None = None,
                    floor_from: Motion | None = None, **kwargs) -> list[Motion]:
    """Every frame of ``poses`` is a key pose, placed at the output frame given in ``at``; the constraints of
    ``inbetween_clip`` (``joints``, ``path``, ``path_from``, ``fix_feet``) apply, and so does another rig
    (``map``, ``reference_frame``: a frame of ``poses``, or of ``rig_from`` when given).

    ``rig_from``: the clip the poses were taken from (another rig's). Retargeting calibrates the rig from the
    motion it is given (the floor, the up axis, which way the elbows and knees bend, how the feet stand), so with
    the whole clip the same key poses give what ``inbetween_clip`` gives; ``floor_from``: the part of it whose
    lowest ankle is the floor (default ``rig_from``)."""
    where = str(poses) if not isinstance(poses, Motion) else "key poses"
    poses = _as_motion(poses)
    at = [int(a) for a in at]
    if len(at) != poses.num_frames:
        raise KeyframeError(f"at: {len(at)} frames given for the {poses.num_frames} poses in the file", param="at")
    check_request(at, kwargs.get("length"), kwargs.get("num_samples", 1))
    kwargs = _constraints(model, at, kwargs)
    check_values(poses, where)
    from kinetween.sampling.on_rig import rig_context

    if rig_from is None:
        rig = rig_context(model, poses, map, reference_frame, where=where)
    else:
        rig = rig_context(model, rig_from, map, reference_frame, floor_from=floor_from, where=where)
    return _inbetween_on(model, rig, poses.with_frames(poses.local_rotations, poses.local_positions, model.fps), at,
                         poses if floor_from is None else floor_from, kwargs)


def stitch(model, clips, *, map=None, reference_frame: int | None = None, **kwargs) -> Motion:
    """``sampling.stitch.stitch`` with its inputs checked first: every clip has finite values within range,
    ``transition`` and ``context`` are positive, the output is not larger than kinetween makes. Clips of another
    rig (all of one) are stitched on the model's body and come back on the rig, every clip frame exact
    (``map``, ``reference_frame``: a frame of the first clip)."""
    clips = list(clips)
    check_seed(kwargs.get("seed", 0))
    for i, c in enumerate(clips, start=1):
        check_values(c, f"clip {i}")
    for name in ("transition", "context"):
        v = kwargs.get(name, 1)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= MAX_OUTPUT_FRAMES:
            raise KeyframeError(f"{name}: must be an integer from 1 to {MAX_OUTPUT_FRAMES}, got {v!r}", param=name)
    if clips:
        total = sum(c.num_frames for c in clips) + kwargs.get("transition", 0) * (len(clips) - 1)
        if total * clips[0].skeleton.num_joints > MAX_JOINT_FRAMES:
            raise KeyframeError(f"stitch: the output would be {total:,} frames of {clips[0].skeleton.num_joints} "
                                f"joints, more than kinetween makes ({MAX_JOINT_FRAMES:,} frames x joints)")
    from kinetween.sampling.on_rig import rig_context, stitch_on_rig
    from kinetween.sampling.stitch import stitch as _stitch

    rig = rig_context(model, clips[0], map, reference_frame, where="clip 1") if clips and model is not None else None
    if rig is not None:
        return stitch_on_rig(model, clips, rig, **kwargs)
    return _stitch(model, clips, **kwargs)


def inbetween(model, poses: Motion, at, **kwargs) -> list[Motion]:
    """``sampling.inbetween.inbetween``: the key poses ``poses`` (a Motion at the model's fps) placed at ``at``,
    without the checks of ``inbetween_poses``."""
    from kinetween.sampling.inbetween import inbetween as _inbetween

    return _inbetween(model, poses, at, **kwargs)
