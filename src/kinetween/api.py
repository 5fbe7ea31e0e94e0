"""The Python API: load a model, in-between from key poses, stitch clips, read and write motions.

    import kinetween as kt
    model = kt.load_model()                       # the shipped model (or a checkpoint folder)
    clip = kt.load_bvh("walk.bvh")
    [out] = kt.inbetween_clip(model, clip, [0, 1, 2, 40])   # key poses: output frames 0-2 and 40
    kt.save_bvh(out, "walk_inbetween.bvh")

Every entry point (the CLI's ``inbetween``, its ``--jobs`` lists, the server's /api/inbetween) builds an
``InbetweenRequest`` and calls ``run_inbetween``, which checks, generates and writes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path

import numpy as np

from kinetween.checks import (MOTION_EXTENSIONS, POSITION_LIMIT, check_fps, check_motion_path,  # noqa: F401
                              check_request, check_resample, check_values, output_frames, resample)
from kinetween.config import MAX_OUTPUT_FRAMES, MAX_RENDER_FRAMES, SampleConfig, check_seed
from kinetween.assets import SHIPPED_MODEL
from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.motion import Motion
from kinetween.diffusion.keyframes import frame_list, parse_frame_spec  # noqa: F401
from kinetween.errors import CheckpointError, KeyframeError, KinetweenError, quote
from kinetween.fileio import MAX_JOINT_FRAMES, StagedFiles, check_outputs
from kinetween.jobs import job_joints, job_request, read_jobs  # noqa: F401 (the --jobs lists)
from kinetween.request import InbetweenRequest, InbetweenResult



__all__ = ["load_model", "load_bvh", "save_bvh", "load_motion", "save_motion", "inbetween", "inbetween_clip",
           "inbetween_poses", "stitch", "run_inbetween", "InbetweenRequest", "InbetweenResult", "Motion",
           "SampleConfig", "SHIPPED_MODEL"]


def load_model(checkpoint=None, device: str = "cpu"):
    """A checkpoint folder (``run/best``), or the model shipped with kinetween when None (verified against its
    SHA256SUMS: a shipped model without them, or not matching them, is refused)."""
    from kinetween.training.checkpoint import load_model as _load_checkpoint

    if checkpoint is None:
        if not (SHIPPED_MODEL / "config.json").exists():
            raise CheckpointError(f"no shipped model at {SHIPPED_MODEL}; pass --checkpoint RUN/best")
        return _load_checkpoint(SHIPPED_MODEL, device=device, require_checksums=True)
    return _load_checkpoint(checkpoint, device=device)


def load_motion(path, *, body_model=None) -> Motion:
    """A ``.bvh`` file, or an AMASS ``.npz`` (``body_model``: an SMPL-H/X model file; see data/amass.py)."""
    if Path(path).suffix.lower() == ".npz":
        from kinetween.data.amass import load_amass

        return load_amass(path, body_model=body_model)
    if body_model is not None:
        raise KinetweenError(f"{path}: a body model applies to AMASS .npz motions only")
    return load_bvh(path)


def save_motion(motion: Motion, path) -> None:
    """By the extension: ``.bvh`` BVH, ``.glb`` binary glTF 2.0, ``.gltf`` glTF 2.0 JSON with the buffer embedded
    (metres; see gltf.py); any other extension is refused (KinetweenError), nothing is written."""
    ext = check_motion_path(path)
    if ext in (".glb", ".gltf"):
        from kinetween.gltf import save_gltf

        return save_gltf(motion, path)
    save_bvh(motion, path)


def _as_motion(m) -> Motion:
    return m if isinstance(m, Motion) else load_motion(m)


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
    return [rig.to_rig(o, poses, keys) for o in outs]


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


# --- one request, from any entry point ----------------------------------------------------------------------------

def check_outputs_of(requests, previews=(), inputs=()) -> None:
    """What ``run_inbetween`` would write, checked before the model is loaded: motion files kinetween writes,
    no output twice, none an input (KinetweenError naming the file)."""
    for r in requests:
        if r.out is not None:
            check_motion_path(r.out, "out")
    outs = [p for r in requests if r.out is not None for p in r.outputs(previews)]
    check_outputs(outs, [i for r in requests for i in r.inputs()] + [i for i in inputs if i])


def run_inbetween(model, requests, *, previews=(), device: str = "cpu", inputs=(),
                  progress=None) -> list[InbetweenResult]:
    """Every entry point's in-betweening: each request generated (on ``device``) and, with ``out``, written with
    its ``previews`` (".gif", ".mp4"). When anything is written, every request is checked first by a dry run with
    the interpolation baseline, which goes through every check the model does (inputs, key frames, skeleton,
    window limits) in milliseconds, as is the size of what it writes; then all the files appear or none do
    (``fileio.StagedFiles``). An error names the request's ``label``. ``progress(done, total)``: passed to each
    request's generation (``sampling/progress.py``; it may raise ``Cancelled``)."""
    requests = list(requests)
    writes = any(r.out is not None for r in requests)
    if writes:
        check_outputs_of(requests, previews, inputs)
        for r in requests:
            with _labelled(r):
                check_request(r.frames(), r.length, r.num_samples)
                with warnings.catch_warnings():  # the check's warnings are the run's: said once, by the run
                    warnings.simplefilter("ignore")
                    dry = _generate(model, dataclasses.replace(r, num_samples=1, method="interpolation"), "cpu")
                _check_written(dry[0], r.outputs(previews)[0], r.fps, previews)
    results = []
    with StagedFiles() as staged:
        for r in requests:
            with _labelled(r):
                motions = _generate(model, r, device, progress)
                keys = r.frames()
                if r.fps is not None:  # quintic splines through the model's frames (keys kept exactly)
                    motions = [resample(m, r.fps, "fps") for m in motions]
                paths = _stage(staged, motions, r, previews, keys) if r.out is not None else []
                results.append(InbetweenResult(motions, keys, paths))
    return results


class _labelled:
    """Errors inside prefixed with the request's label ("job 2: ..."), or passed on as they are."""

    def __init__(self, request):
        self.label = request.label

    def __enter__(self):
        return self

    def __exit__(self, kind, err, tb):
        if self.label and isinstance(err, KinetweenError):
            raise KinetweenError(f"{self.label}: {err}") from None
        return False


def _generate(model, r: InbetweenRequest, device: str, progress=None) -> list[Motion]:
    check_seed(r.seed)
    if r.fps is not None:
        check_fps(r.fps, "fps")
    kw = dict(length=r.length, num_samples=r.num_samples, seed=r.seed, config=r.config, method=r.method,
              device=device, fix_feet=r.fix_feet, map=r.map, reference_frame=r.reference_frame)
    if progress is not None:
        kw["progress"] = progress
    if r.joints is not None:
        kw["joints"] = r.joints
    if r.path is not None:
        kw["path"] = r.path
    if r.path_from is not None:
        kw["path_from"], kw["path_facing"] = r.path_from, r.path_facing
    keys = r.frames()
    if r.poses is None:
        return inbetween_clip(model, r.clip, keys, start_frame=r.start_frame, **kw)
    poses = r.poses
    if r.pose_frames is not None:
        check_request(keys, r.length, r.num_samples)
        frames = frame_list(r.pose_frames, "pose_frames")
        if len(frames) != len(keys):
            raise KeyframeError(f"pose_frames: {len(frames)} frames given for the {len(keys)} in at",
                                param="pose_frames")
        clip = _as_motion(poses)
        poses, source = _retimed_poses(model, clip, frames, r.start_frame, r.name or "poses")
        kw.update(rig_from=clip, floor_from=source)  # calibrated from the clip, as inbetween_clip is
    return inbetween_poses(model, poses, keys, **kw)


def _retimed_poses(model, motion: Motion, pose_frames, start_frame: int, label: str) -> tuple[Motion, Motion]:
    """The poses of ``motion`` (resampled to the model's fps from ``start_frame``) at ``pose_frames``, and that
    resampled motion."""
    if not 0 <= start_frame < motion.num_frames:
        raise KeyframeError(f"start_frame: {start_frame!r} is outside the clip's 0..{motion.num_frames - 1}",
                            param="start_frame")
    check_values(motion, label, slice(start_frame, None))
    source = resample(motion.slice(start_frame), model.fps, "fps", source=label)
    late = [f for f in pose_frames if f >= source.num_frames]
    if late:
        raise KeyframeError(f"pose_frames: frame {late[0]} is past the end of the clip ({source.num_frames} frames "
                            f"at {model.fps:g} fps from source frame {start_frame})", param="pose_frames")
    return (Motion(source.skeleton, model.fps, source.local_rotations[pose_frames],
                   source.local_positions[pose_frames]), source)


def _check_written(motion: Motion, path, fps, previews) -> None:
    """What writing ``motion`` to ``path`` (resampled to ``fps``, with previews) would make: the frame count
    after resampling, a preview's length."""
    n = check_resample(motion, fps, "fps") if fps is not None else motion.num_frames
    for ext in previews:
        if n > MAX_RENDER_FRAMES:
            raise KinetweenError(f"{Path(path).with_suffix(ext)}: a preview of {n} frames is longer than kinetween "
                                 f"renders ({MAX_RENDER_FRAMES} frames); drop --gif/--mp4 or use a lower --fps")


def _stage(staged: StagedFiles, motions, r: InbetweenRequest, previews, highlight) -> list[Path]:
    """Each motion and its previews written to ``staged`` (nothing appears until every file is written); the
    motion files' paths."""
    paths = r.outputs()
    for m, p in zip(motions, paths):
        staged.write(p, lambda tmp, m=m: save_motion(m, tmp))
        for ext in previews:
            from kinetween.render import render_motion  # matplotlib, only for a preview

            scale = (r.fps or m.fps) / m.fps
            staged.write(p.with_suffix(ext), lambda tmp, m=m: render_motion(
                m, tmp, highlight=[min(int(round(h * scale)), m.num_frames - 1) for h in highlight]))
    return paths

