"""The Python API: load a model, in-between from key poses, stitch clips, read and write motions.

    import kinetween as kt
    model = kt.load_model()                       # the shipped model (or a checkpoint folder)
    clip = kt.load_bvh("walk.bvh")
    [out] = kt.inbetween_clip(model, clip, [0, 1, 2, 40])   # key poses: output frames 0-2 and 40
    kt.save_bvh(out, "walk_inbetween.bvh")

Every entry point (the CLI's ``inbetween``, its ``--jobs`` lists, the server's /api/inbetween) builds an
``InbetweenRequest`` and calls ``run_inbetween``, which checks, generates and writes.

Where it lives: ``load_model`` and the request path (``run_inbetween``) are here; the in-between and stitch calls
on clips and poses (``inbetween_clip``, ``inbetween_poses``, ``stitch``, ``inbetween``) are ``entry_points.py``; the
constraint arguments (``path_from_rows``, ``path_from_clip``, ``anchor_path``, ``joint_groups``) are
``constraint_inputs.py``; ``load_motion`` and ``save_motion`` are ``motion_files.py``. All are importable from here.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

from kinetween.assets import SHIPPED_MODEL
from kinetween.checks import (MOTION_EXTENSIONS, POSITION_LIMIT, check_fps, check_motion_path,  # noqa: F401
                              check_request, check_resample, check_values, output_frames, resample)
from kinetween.config import MAX_RENDER_FRAMES, SampleConfig, check_seed
from kinetween.constraint_inputs import (anchor_path, joint_groups, path_from_clip, path_from_rows,  # noqa: F401
                                         read_path)
from kinetween.data.bvh import load_bvh, save_bvh  # noqa: F401
from kinetween.data.motion import Motion
from kinetween.diffusion.keyframes import frame_list, parse_frame_spec  # noqa: F401
from kinetween.entry_points import inbetween, inbetween_clip, inbetween_poses, stitch  # noqa: F401
from kinetween.errors import CheckpointError, KeyframeError, KinetweenError
from kinetween.fileio import StagedFiles, check_outputs
from kinetween.jobs import job_joints, job_request, read_jobs  # noqa: F401 (the --jobs lists)
from kinetween.motion_files import _as_motion, load_motion, save_motion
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
