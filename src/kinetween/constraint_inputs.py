"""The constraint arguments of the API's in-betweens, from what a caller gives to what sampling takes: a root
``path`` as a file, as rows (``path_from_rows``) or borrowed from a clip (``path_from_clip``, then ``anchor_path``
at the key poses), the frames a ``joints`` mapping keys, and the joint groups a key can name (``joint_groups``).
``kinetween.api`` re-exports the public ones; ``entry_points.py`` applies them."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from kinetween.checks import check_resample, check_values
from kinetween.config import MAX_OUTPUT_FRAMES
from kinetween.data.motion import Motion
from kinetween.errors import KeyframeError, quote
from kinetween.motion_files import _as_motion


def joint_groups(model) -> dict[str, list[str]]:
    """The named joint groups a key pose can constrain on this model's skeleton: {group: joint names}."""
    from kinetween.sampling.constraints import joint_groups as _groups

    return {g: [model.skeleton.names[j] for j in js] for g, js in _groups(model.skeleton, model.layout).items()}


def read_path(path):
    """A root path file (``frame, x, z[, yaw]`` rows; see ``sampling.constraints.read_path_csv``) -> RootPath."""
    from kinetween.sampling.constraints import read_path_csv

    return read_path_csv(path)


def path_from_rows(rows, what: str = "path"):
    """``[[frame, x, z], ...]`` or ``[[frame, x, z, yaw_deg], ...]`` (a path file's rows as a list, e.g. from JSON)
    -> RootPath, checked as ``read_path_csv`` checks a file, the messages naming ``what`` and the row (from 1)."""
    from kinetween.sampling.constraints import RootPath

    def shown(v):  # a value as the message shows it: a string as itself, anything else as JSON
        return quote(v if isinstance(v, str) else json.dumps(v, default=str)[:80])

    if isinstance(rows, (str, bytes)) or not isinstance(rows, (list, tuple)):
        raise KeyframeError(f"{what}: expected a list of [frame, x, z] or [frame, x, z, yaw] rows, got {shown(rows)}", param=what)
    if not rows:
        raise KeyframeError(f"{what}: no path rows (expected rows of frame, x, z[, yaw])", param=what)
    out, width, seen = [], None, set()
    for n, row in enumerate(rows, start=1):
        where = f"{what}: row {n}"
        if not isinstance(row, (list, tuple)) or len(row) not in (3, 4):
            got = len(row) if isinstance(row, (list, tuple)) else shown(row)
            raise KeyframeError(f"{where}: expected 3 or 4 values (frame, x, z[, yaw]), got {got}")
        if width is not None and len(row) != width:
            raise KeyframeError(f"{where}: expected {width} values like the rows before, got {len(row)}")
        width = len(row)
        frame = row[0]
        if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)) or not 0 <= frame < 10_000_000:
            raise KeyframeError(f"{where}: frame must be a non-negative integer, got {shown(frame)}")
        bad = next((v for v in row[1:] if isinstance(v, bool) or not isinstance(v, (int, float, np.number))), None)
        if bad is not None:
            raise KeyframeError(f"{where}: not a number: {shown(bad)}")
        values = [float(v) for v in row[1:]]
        if not all(math.isfinite(v) and abs(v) <= 1e7 for v in values):
            raise KeyframeError(f"{where}: values must be finite and within 1e7, got {shown(list(row))}")
        if int(frame) in seen:
            raise KeyframeError(f"{where}: frame {int(frame)} is given twice")
        seen.add(int(frame))
        out.append((int(frame), *values))
    a = np.asarray(out, dtype=np.float64)
    return RootPath(a[:, 0].astype(np.int64), a[:, 1:3].copy(), np.deg2rad(a[:, 3]) if width == 4 else None)


def path_from_clip(model, clip, *, length: int | None = None, facing: bool = True):
    """The trajectory joint's ground path (and facing) of ``clip`` (a Motion or a motion file), at the model's
    fps from the clip's first frame, at most ``length`` frames -> RootPath."""
    from kinetween.sampling.constraints import path_from_motion
    from kinetween.sampling.inbetween import check_skeleton_layout

    where = str(clip) if not isinstance(clip, Motion) else "path clip"
    clip = _as_motion(clip)
    check_values(clip, where)
    check_resample(clip, model.fps, "path_from", source=where)
    from kinetween.sampling.on_rig import rig_context

    rig = rig_context(model, clip, where=f"{where}: path_from")  # another rig: its hips' path, in its own units
    if rig is None:
        check_skeleton_layout(model, clip, f"{where}: path_from")
        return path_from_motion(clip, model.layout, model.fps, facing=facing, length=length)
    path = path_from_motion(rig.to_body(clip), model.layout, model.fps, facing=facing, length=length)
    return dataclasses.replace(path, xz=np.asarray(path.xz) / rig.scale(clip))


def _constraints(model, keys, kwargs: dict) -> dict:
    """``path`` given as a file or as rows (``path_from_rows``) and ``path_from`` (a clip) -> ``path`` as a RootPath
    (``path_from`` is cut to the output's length); the other keyword arguments unchanged."""
    from kinetween.sampling.constraints import RootPath

    kwargs = dict(kwargs)
    path, source = kwargs.pop("path", None), kwargs.pop("path_from", None)
    if path is not None and source is not None:
        raise KeyframeError("path: give a path or path_from (a clip), not both", param="path")
    if isinstance(path, (list, tuple)):
        path = path_from_rows(path)
    elif path is not None and not isinstance(path, RootPath):
        path = read_path(path)
    if source is not None:
        length = kwargs.get("length") or max(keys) + 1
        path = path_from_clip(model, source, length=length, facing=kwargs.pop("path_facing", True))
        kwargs["_borrowed"] = True  # anchored at the key poses once they are known (anchor_path)
    kwargs.pop("path_facing", None)
    if path is not None:
        kwargs["path"] = path
    return kwargs


def anchor_path(path, poses: Motion, at, layout):
    """A path borrowed from another clip (``path_from``), moved so that it starts where the character is: its
    shape and facing kept, its place not. It is shifted on the ground so that it passes through the root of the
    key pose it takes over from: the last key at or before the path's first frame that is not a key (the first
    key when none is before it); at that frame, or the path's frame nearest it."""
    from kinetween.data.kinematics import forward_kinematics
    from kinetween.sampling.constraints import RootPath

    at = [int(a) for a in at]
    free = [int(f) for f in path.frames if int(f) not in set(at)]
    before = [i for i, a in enumerate(at) if free and a <= min(free)]
    k = max(before, key=lambda i: at[i]) if before else int(np.argmin(at))
    _, g = forward_kinematics(poses.local_rotations[k:k + 1], poses.local_positions[k:k + 1], poses.skeleton.parents)
    root = g[0, layout.trajectory_joint][[0, 2]]
    frames = np.asarray(path.frames)
    i = int(np.argmin(np.abs(frames - at[k])))
    xz = np.asarray(path.xz, dtype=np.float64) + (root - np.asarray(path.xz[i], dtype=np.float64))
    keep = frames >= min(at[k], int(frames[i]))  # before it the key poses lead, not the borrowed path
    yaw = None if path.yaw is None else np.asarray(path.yaw)[keep]
    return RootPath(frames[keep], xz[keep], yaw)


def _anchored(model, kwargs: dict, poses: Motion, at) -> dict:
    if kwargs.pop("_borrowed", False) and kwargs.get("path") is not None:
        kwargs["path"] = anchor_path(kwargs["path"], poses, at, model.layout)
    return kwargs


def _joint_frames(kwargs: dict, keys: list[int]) -> list[int]:
    """Key frames plus the frames ``joints`` keys that are not among them (a partial key is a key: its pose is
    taken from the clip like the others')."""
    joints = kwargs.get("joints")
    if not isinstance(joints, dict):
        return keys
    extra = []
    for f in joints:
        try:
            f = int(f)
        except (TypeError, ValueError):
            continue  # key_feature_mask names it
        if f not in keys and f not in extra and 0 <= f < MAX_OUTPUT_FRAMES:
            extra.append(f)
    return keys + sorted(extra)
