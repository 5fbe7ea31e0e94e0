"""The Python API: load a model, in-between from key poses, stitch clips, read and write motions.

    import kinetween as kt
    model = kt.load_model()                       # the shipped model (or a checkpoint folder)
    clip = kt.load_bvh("walk.bvh")
    [out] = kt.inbetween_clip(model, clip, [0, 1, 2, 40])   # key poses: output frames 0-2 and 40
    kt.save_bvh(out, "walk_inbetween.bvh")
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np

from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.motion import Motion
from kinetween.errors import CheckpointError, KeyframeError, KinetweenError, quote
from kinetween.fileio import (MAX_FPS, MAX_GENERATED_FRAMES, MAX_JOINT_FRAMES, MAX_JSON_BYTES, MAX_OUTPUT_FRAMES,
                              MAX_SAMPLES, MIN_FPS, check_outputs, json_depth_ok, read_bytes_limited)

SHIPPED_MODEL = Path(__file__).parent / "assets" / "model"


def __getattr__(name):
    """``inbetween`` and ``SampleConfig`` are imported on first use: they import torch, which reading, converting and
    drawing motions (``kinetween info`` / ``convert`` / ``render``, ``kinetween --help``) never need."""
    if name in ("inbetween", "SampleConfig"):
        from kinetween.sampling import inbetween as sampling

        return getattr(sampling, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["load_model", "load_bvh", "save_bvh", "load_motion", "save_motion", "inbetween", "inbetween_clip",
           "inbetween_poses", "stitch", "Motion", "SampleConfig", "SHIPPED_MODEL"]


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


MOTION_EXTENSIONS = (".bvh", ".glb", ".gltf")


def check_motion_path(path, what: str = "output") -> str:
    """The extension of a motion output, or KinetweenError naming the file when it is not one kinetween writes
    (a GIF, MP4 or PNG is a preview: ``--gif`` / ``--mp4`` / ``kinetween render``)."""
    ext = Path(path).suffix.lower()
    if ext not in MOTION_EXTENSIONS:
        hint = " (for a preview use --gif / --mp4, or `kinetween render`)" if ext in (".gif", ".mp4", ".png") else ""
        raise KinetweenError(f"{path}: cannot write a motion as {ext or 'a file without extension'!r}; the {what} must "
                             f"end in {', '.join(MOTION_EXTENSIONS)}{hint}")
    return ext


def save_motion(motion: Motion, path) -> None:
    """By the extension: ``.bvh`` BVH, ``.glb`` binary glTF 2.0, ``.gltf`` glTF 2.0 JSON with the buffer embedded
    (metres; see gltf.py); any other extension is refused (KinetweenError), nothing is written."""
    ext = check_motion_path(path)
    if ext in (".glb", ".gltf"):
        from kinetween.gltf import save_gltf

        return save_gltf(motion, path)
    save_bvh(motion, path)


def output_frames(motion: Motion, fps: float) -> int:
    """How many frames ``motion.resample(fps)`` makes (phase 0), computed without making them."""
    if abs(fps - motion.fps) < 1e-9:
        return motion.num_frames
    ratio = motion.fps / fps
    if abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1:
        k = int(round(ratio))
        return -(-motion.num_frames // k)
    n = (motion.num_frames - 1) / ratio + 1e-9
    return int(min(n, 1e18)) + 1


def check_fps(fps, what: str = "fps") -> float:
    """A frame rate kinetween works at: finite, MIN_FPS..MAX_FPS."""
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise KinetweenError(f"{what}: expected a frame rate, got {quote(fps)}") from None
    if not (math.isfinite(value) and MIN_FPS <= value <= MAX_FPS):
        raise KinetweenError(f"{what}: must be a frame rate from {MIN_FPS:g} to {MAX_FPS:g}, got {fps}")
    return value


def check_resample(motion: Motion, fps: float, what: str = "fps", source=None) -> int:
    """The frame count of ``motion`` resampled to ``fps``, or KinetweenError when the rate is out of range or the
    result would exceed ``MAX_JOINT_FRAMES`` frames x joints."""
    fps = check_fps(fps, what)
    n = output_frames(motion, fps)
    J = motion.skeleton.num_joints
    if n * J > MAX_JOINT_FRAMES:
        src = f"{source}: " if source is not None else ""
        raise KinetweenError(f"{src}{motion.num_frames} frames at {motion.fps:g} fps resampled to {fps:g} fps would be "
                             f"{n:,} frames of {J} joints, more than kinetween makes ({MAX_JOINT_FRAMES:,} frames x "
                             f"joints)")
    return n


def resample(motion: Motion, fps: float, what: str = "fps", source=None) -> Motion:
    """``motion.resample(fps)`` with the rate and the size of the result checked first (``check_resample``), so
    that a slow clip (``Frame Time: 1000``) or ``--fps 1e6`` is an error, not 10 GB."""
    check_resample(motion, fps, what, source)
    return motion.resample(float(fps))


POSITION_LIMIT = 1e7  # |translation| in file units (cm: 100 km); beyond it forward kinematics loses all precision


def check_values(motion: Motion, where, frames=None) -> None:
    """KinetweenError naming ``where`` and the first frame (and joint) whose rotation is not finite or whose
    translation is not finite or beyond ``POSITION_LIMIT``; ``frames`` (a slice or indices) limits the check."""
    sel = slice(None) if frames is None else frames
    pos, rot = motion.local_positions[sel], motion.local_rotations[sel]
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(pos) <= POSITION_LIMIT).all(axis=-1) | ~np.isfinite(rot).all(axis=-1)  # (T, J)
    if bad.any():
        t, j = (int(i) for i in np.argwhere(bad)[0])
        frame = int(np.arange(motion.num_frames)[sel][t])
        name = quote(motion.skeleton.names[j])
        if not np.isfinite(rot[t, j]).all():
            raise KinetweenError(f"{where}: frame {frame}: joint {name} has a rotation that is not finite")
        value = float(pos[t, j][np.argmax(~(np.abs(pos[t, j]) <= POSITION_LIMIT))])
        raise KinetweenError(f"{where}: frame {frame}: joint {name} has a translation of {value:g}, beyond the "
                             f"{POSITION_LIMIT:g} kinetween works with")


def _as_motion(m) -> Motion:
    return m if isinstance(m, Motion) else load_motion(m)


def check_request(keys, length=None, num_samples: int = 1) -> None:
    """The size of an in-betweening request, before anything is generated: key frames and ``length`` within
    ``MAX_OUTPUT_FRAMES``, ``num_samples`` within ``MAX_SAMPLES``, and their product within
    ``MAX_GENERATED_FRAMES``. Raises KeyframeError naming the parameter."""
    if isinstance(num_samples, bool) or not isinstance(num_samples, (int, np.integer)) or not 1 <= num_samples <= MAX_SAMPLES:
        raise KeyframeError(f"num_samples: must be an integer from 1 to {MAX_SAMPLES}, got {num_samples!r}")
    if length is not None and (isinstance(length, bool) or not isinstance(length, (int, np.integer))
                               or not 1 <= length <= MAX_OUTPUT_FRAMES):
        raise KeyframeError(f"length: must be an integer from 1 to {MAX_OUTPUT_FRAMES}, got {length!r}")
    keys = list(keys)
    if keys and max(keys) >= MAX_OUTPUT_FRAMES:
        raise KeyframeError(f"keyframes: frame {max(keys)} is past the longest output kinetween makes "
                            f"({MAX_OUTPUT_FRAMES} frames)")
    frames = length if length is not None else (max(keys) + 1 if keys else 1)
    if frames * num_samples > MAX_GENERATED_FRAMES:
        raise KeyframeError(f"num_samples: {num_samples} samples of {frames} frames is {frames * num_samples:,} frames to "
                            f"generate, more than kinetween makes in one request ({MAX_GENERATED_FRAMES:,})")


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
        raise KeyframeError(f"{what}: expected a list of [frame, x, z] or [frame, x, z, yaw] rows, got {shown(rows)}")
    if not rows:
        raise KeyframeError(f"{what}: no path rows (expected rows of frame, x, z[, yaw])")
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
        raise KeyframeError("path: give a path or path_from (a clip), not both")
    if isinstance(path, (list, tuple)):
        path = path_from_rows(path)
    elif path is not None and not isinstance(path, RootPath):
        path = read_path(path)
    if source is not None:
        length = kwargs.get("length") or max(keys) + 1
        path = path_from_clip(model, source, length=length, facing=kwargs.pop("path_facing", True))
    kwargs.pop("path_facing", None)
    if path is not None:
        kwargs["path"] = path
    return kwargs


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
        raise KeyframeError("keyframes: no key frame given")
    check_request(keys, kwargs.get("length"), kwargs.get("num_samples", 1))
    kwargs = _constraints(model, keys, kwargs)
    if isinstance(start_frame, bool) or not isinstance(start_frame, (int, np.integer)) \
            or not 0 <= start_frame < clip.num_frames:
        raise KeyframeError(f"start_frame: {start_frame!r} is outside the clip's 0..{clip.num_frames - 1}")
    check_values(clip, where, slice(int(start_frame), None))
    source = resample(clip.slice(int(start_frame)), model.fps, "fps", source=where)
    length = kwargs.get("length")
    if min(keys) >= 0 and source.num_frames <= max(keys) < (length or max(keys) + 1):
        raise KeyframeError(f"keyframes: frame {max(keys)} is past the end of the clip ({source.num_frames} frames "
                            f"at {model.fps:g} fps from source frame {start_frame})")
    take = np.clip(keys, 0, source.num_frames - 1)
    poses = Motion(source.skeleton, model.fps, source.local_rotations[take], source.local_positions[take])
    from kinetween.sampling.on_rig import rig_context

    rig = rig_context(model, clip, map, reference_frame, floor_from=source, where=where)
    return _inbetween_on(model, rig, poses, keys, source, kwargs)


def _inbetween_on(model, rig, poses: Motion, keys, floor_clip: Motion, kwargs) -> list[Motion]:
    """``inbetween`` on the model's body, and back onto the rig when ``rig`` (a RigContext) is given."""
    from kinetween.sampling.inbetween import inbetween

    if rig is None:
        return inbetween(model, poses, keys, **kwargs)
    from kinetween.sampling.on_rig import path_to_body

    if kwargs.get("path") is not None:
        kwargs = dict(kwargs, path=path_to_body(kwargs["path"], rig, floor_clip))
    outs = inbetween(model, rig.to_body(poses), keys, **kwargs)
    return [rig.to_rig(o, poses, keys) for o in outs]


def inbetween_poses(model, poses, at, *, map=None, reference_frame: int | None = None, **kwargs) -> list[Motion]:
    """Every frame of ``poses`` is a key pose, placed at the output frame given in ``at``; the constraints of
    ``inbetween_clip`` (``joints``, ``path``, ``path_from``, ``fix_feet``) apply, and so does another rig
    (``map``, ``reference_frame``: a frame of ``poses``)."""
    where = str(poses) if not isinstance(poses, Motion) else "key poses"
    poses = _as_motion(poses)
    at = [int(a) for a in at]
    if len(at) != poses.num_frames:
        raise KeyframeError(f"at: {len(at)} frames given for the {poses.num_frames} poses in the file")
    check_request(at, kwargs.get("length"), kwargs.get("num_samples", 1))
    kwargs = _constraints(model, at, kwargs)
    check_values(poses, where)
    from kinetween.sampling.on_rig import rig_context

    rig = rig_context(model, poses, map, reference_frame, where=where)
    return _inbetween_on(model, rig, poses.with_frames(poses.local_rotations, poses.local_positions, model.fps), at,
                         poses, kwargs)


def stitch(model, clips, *, map=None, reference_frame: int | None = None, **kwargs) -> Motion:
    """``sampling.stitch.stitch`` with its inputs checked first: every clip has finite values within range,
    ``transition`` and ``context`` are positive, the output is not larger than kinetween makes. Clips of another
    rig (all of one) are stitched on the model's body and come back on the rig, every clip frame exact
    (``map``, ``reference_frame``: a frame of the first clip)."""
    clips = list(clips)
    for i, c in enumerate(clips, start=1):
        check_values(c, f"clip {i}")
    for name in ("transition", "context"):
        v = kwargs.get(name, 1)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= MAX_OUTPUT_FRAMES:
            raise KeyframeError(f"{name}: must be an integer from 1 to {MAX_OUTPUT_FRAMES}, got {v!r}")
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


def parse_frames(text, what: str = "keyframes", limit: int = MAX_OUTPUT_FRAMES) -> list[int]:
    """A frame list such as "0-9,40" -> [0, ..., 9, 40], every frame in 0..limit-1 and checked before the list
    is made (so "0-99999999" is an error, not 100 million integers). Raises KeyframeError naming ``what``."""
    from kinetween.diffusion.keyframes import parse_frame_spec

    text = str(text)
    if len(text) > 100_000:
        raise KeyframeError(f"{what}: frame list of {len(text):,} characters is too long")
    total = 0
    for part in filter(None, (p.strip() for p in text.split(","))):
        bounds = part.split("-", 1) if "-" in part[1:] else [part]
        if "-" in part[1:] and part.startswith("-"):
            bounds = ["-" + part[1:].split("-", 1)[0], part[1:].split("-", 1)[1]]
        try:
            lo, hi = int(bounds[0]), int(bounds[-1])
        except ValueError:
            raise KeyframeError(f"{what}: cannot read {quote(part)} in the frame list (use e.g. 0-9,40)") from None
        for v in (lo, hi):
            if not 0 <= v < limit:
                raise KeyframeError(f"{what}: frame {v} is outside 0..{limit - 1} (the longest output kinetween "
                                    f"makes is {limit} frames)")
        total += max(0, hi - lo + 1)
        if total > limit:
            raise KeyframeError(f"{what}: more than {limit} frames in the list")
    try:
        return parse_frame_spec(text)
    except KeyframeError as err:
        raise KeyframeError(f"{what}: {str(err)[:200]}") from None


JOB_KEYS = ("clip", "start_frame", "keyframes", "poses", "at", "out", "length", "seed", "joints", "path", "path_from",
            "fix_feet", "map", "reference_frame")


MAX_JOBS = 1000
MAX_SEED = 2**63 - 1


def read_jobs(path) -> list[dict]:
    """A JSON job list for ``kinetween inbetween --jobs``: every job checked (keys, types, ranges, one source, an
    output kinetween can write, no output twice, no output that is an input) before any runs. Raises
    KinetweenError naming the file and the job."""
    import json

    try:
        raw = read_bytes_limited(path, MAX_JSON_BYTES, "job list")
        text = raw.decode("utf-8")
    except OSError as err:
        raise KinetweenError(f"{path}: cannot read the job list ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise KinetweenError(f"{path}: not a JSON job list (not UTF-8 text: byte {err.start})") from None
    if not json_depth_ok(text):
        raise KinetweenError(f"{path}: not a job list (JSON nested too deeply)")
    try:
        jobs = json.loads(text)
    except (RecursionError, ValueError) as err:
        raise KinetweenError(f"{path}: not a JSON job list ({str(err)[:200]})") from None
    if not isinstance(jobs, list) or not all(isinstance(j, dict) for j in jobs):
        raise KinetweenError(f"{path}: expected a JSON list of objects")
    if not jobs:
        raise KinetweenError(f"{path}: the job list is empty")
    if len(jobs) > MAX_JOBS:
        raise KinetweenError(f"{path}: {len(jobs)} jobs, more than {MAX_JOBS} in one list")

    def is_int(v):
        return isinstance(v, int) and not isinstance(v, bool)

    for i, job in enumerate(jobs, start=1):
        where = f"{path}: job {i}"
        unknown = sorted(set(job) - set(JOB_KEYS))
        if unknown:
            raise KinetweenError(f"{where}: unknown key(s) {', '.join(quote(u) for u in unknown[:5])}; expected "
                                 f"{', '.join(JOB_KEYS)}")
        for key in ("clip", "poses", "out", "path", "path_from", "map"):
            if job.get(key) is not None and (not isinstance(job[key], str) or not job[key].strip()
                                             or "\0" in job[key]):
                raise KinetweenError(f"{where}: {key} must be a path, got {quote(job[key])}")
        if job.get("path") is not None and job.get("path_from") is not None:
            raise KinetweenError(f"{where}: give path or path_from, not both")
        if job.get("fix_feet") is not None and not isinstance(job["fix_feet"], bool):
            raise KinetweenError(f"{where}: fix_feet must be true or false, got {quote(json.dumps(job['fix_feet']))}")
        if job.get("joints") is not None:
            try:
                job_joints(job)
            except KeyframeError as err:
                raise KinetweenError(f"{where}: {err}") from None
        if (job.get("clip") is None) == (job.get("poses") is None):
            raise KinetweenError(f"{where}: give exactly one of clip (with keyframes) or poses (with at)")
        need, other = ("keyframes", "at") if job.get("clip") is not None else ("at", "keyframes")
        if job.get(need) is None:
            raise KinetweenError(f"{where}: {need} is required with {'clip' if need == 'keyframes' else 'poses'}")
        if job.get(other) is not None or (need == "at" and job.get("start_frame") is not None):
            extra = other if job.get(other) is not None else "start_frame"
            raise KinetweenError(f"{where}: {extra} does not go with {'clip' if need == 'keyframes' else 'poses'}")
        for key, lo, hi in (("start_frame", 0, None), ("length", 1, MAX_OUTPUT_FRAMES), ("seed", 0, MAX_SEED),
                            ("reference_frame", 0, None)):
            v = job.get(key)
            if v is None:
                continue
            if not is_int(v):
                raise KinetweenError(f"{where}: {key} must be an integer, got {quote(json.dumps(v))}")
            if v < lo or (hi is not None and v > hi):
                raise KinetweenError(f"{where}: {key} must be {f'from {lo} to {hi}' if hi else f'>= {lo}'}, got {v}")
        v = job[need]
        if isinstance(v, str):
            try:
                frames = parse_frames(v, need)
            except KeyframeError as err:
                raise KinetweenError(f"{where}: {err}") from None
        elif isinstance(v, list) and v and all(is_int(f) for f in v):
            bad = [f for f in v if not 0 <= f < MAX_OUTPUT_FRAMES]
            if bad:
                raise KinetweenError(f"{where}: {need}: frame {bad[0]} is outside 0..{MAX_OUTPUT_FRAMES - 1}")
            frames = v
        else:
            raise KinetweenError(f"{where}: {need} must be a frame list like \"0-9,40\" or a non-empty list of "
                                 f"integers, got {quote(json.dumps(v))}")
        if len(set(frames)) != len(frames):
            raise KinetweenError(f"{where}: {need}: a frame is given twice")
        if not job.get("out"):
            raise KinetweenError(f"{where}: out is required")
        try:
            check_motion_path(job["out"], "out")
        except KinetweenError as err:
            raise KinetweenError(f"{where}: {err}") from None
    inputs = [j.get(k) for j in jobs for k in ("clip", "poses", "path", "path_from", "map") if j.get(k)]
    check_outputs([j["out"] for j in jobs], inputs + [path], "out")
    return jobs


def job_joints(job: dict) -> dict[int, str] | None:
    """A job's ``joints``: "40:legs,root;45:arms" or {"40": "legs,root" | ["legs", "root"]} -> {frame: groups}.
    Group names are checked against the skeleton when the job runs."""
    from kinetween.sampling.constraints import parse_joints_spec

    v = job.get("joints")
    if v is None:
        return None
    if isinstance(v, str):
        return parse_joints_spec(v, "joints")
    if not isinstance(v, dict) or not v:
        raise KeyframeError("joints: expected \"FRAME:GROUPS;...\" or an object {\"FRAME\": \"GROUPS\" or [GROUPS]}")
    out = {}
    for k, g in v.items():
        if not re.fullmatch(r"\d{1,7}", str(k)):
            raise KeyframeError(f"joints: {quote(k)} is not a frame number")
        if isinstance(g, list) and g and all(isinstance(x, str) for x in g):
            g = ",".join(g)
        if not isinstance(g, str) or not g.strip():
            raise KeyframeError(f"joints: frame {k}: expected group names, got {quote(json.dumps(g))}")
        out[int(k)] = g
    return out


def job_frames(job: dict) -> list[int]:
    """The output frames of a job's key poses (its keyframes or at)."""
    v = job["at"] if job.get("poses") is not None else job["keyframes"]
    return parse_frames(v, "at" if job.get("poses") is not None else "keyframes") if isinstance(v, str) else list(v)


def run_inbetween_job(model, job: dict, *, defaults: dict | None = None, **kwargs) -> tuple[list[Motion], list[int]]:
    """One job ({clip, keyframes[, start_frame]} or {poses, at}, plus optional length and seed over ``defaults``)
    -> (motions, the output frames of the key poses). ``kwargs`` go to ``inbetween``."""
    defaults = defaults or {}
    length = job.get("length")
    kw = dict(kwargs, length=length if length is not None else defaults.get("length"),
              seed=job["seed"] if job.get("seed") is not None else defaults.get("seed", 0))
    for key in ("path", "path_from", "fix_feet", "map", "reference_frame"):
        if job.get(key) is not None:
            kw[key] = job[key]
    if job.get("joints") is not None:
        kw["joints"] = job_joints(job)
    if job.get("poses"):
        if job.get("at") is None:
            raise KinetweenError(f"{job['poses']}: poses need at (the output frame of each pose)")
        at = job_frames(job)
        return inbetween_poses(model, job["poses"], at, **kw), at
    if job.get("clip") is None or job.get("keyframes") is None:
        raise KinetweenError("inbetween: give clip with keyframes, or poses with at")
    at = job_frames(job)
    start = job.get("start_frame") or 0
    return inbetween_clip(model, job["clip"], at, start_frame=start, **kw), at
