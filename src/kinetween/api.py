"""The Python API: load a model, in-between from key poses, stitch clips, read and write motions.

    import kinetween as kt
    model = kt.load_model()                       # the shipped model (or a checkpoint folder)
    clip = kt.load_bvh("walk.bvh")
    [out] = kt.inbetween_clip(model, clip, [0, 1, 2, 40])   # key poses: output frames 0-2 and 40
    kt.save_bvh(out, "walk_inbetween.bvh")
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.motion import Motion
from kinetween.errors import CheckpointError, KeyframeError, KinetweenError
from kinetween.sampling.inbetween import SampleConfig, inbetween
from kinetween.sampling.stitch import stitch
from kinetween.training.checkpoint import load_model as _load_checkpoint

SHIPPED_MODEL = Path(__file__).parent / "assets" / "model"

__all__ = ["load_model", "load_bvh", "save_bvh", "load_motion", "save_motion", "inbetween", "inbetween_clip",
           "inbetween_poses", "stitch", "Motion", "SampleConfig", "SHIPPED_MODEL"]


def load_model(checkpoint=None, device: str = "cpu"):
    """A checkpoint folder (``run/best``), or the model shipped with kinetween when None."""
    if checkpoint is None:
        if not (SHIPPED_MODEL / "config.json").exists():
            raise CheckpointError(f"no shipped model at {SHIPPED_MODEL}; pass --checkpoint RUN/best")
        checkpoint = SHIPPED_MODEL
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
    """``.glb`` writes glTF 2.0 (metres; see gltf.py); anything else BVH."""
    if Path(path).suffix.lower() == ".glb":
        from kinetween.gltf import save_gltf

        return save_gltf(motion, path)
    save_bvh(motion, path)


def _as_motion(m) -> Motion:
    return m if isinstance(m, Motion) else load_motion(m)


def inbetween_clip(model, clip, keyframes, *, start_frame: int = 0, **kwargs) -> list[Motion]:
    """Key poses taken from ``clip`` (resampled to the model's fps from source frame ``start_frame``) at the
    output frames ``keyframes``; the clip need only reach the last key frame."""
    clip = _as_motion(clip)
    if not 0 <= start_frame < clip.num_frames:
        raise KeyframeError(f"start_frame: {start_frame} is outside the clip's 0..{clip.num_frames - 1}")
    source = clip.slice(start_frame).resample(model.fps)
    keys = [int(k) for k in keyframes]  # validated once, by inbetween(); here only what indexing the clip needs
    if not keys:
        raise KeyframeError("keyframes: no key frame given")
    length = kwargs.get("length")
    if min(keys) >= 0 and source.num_frames <= max(keys) < (length or max(keys) + 1):
        raise KeyframeError(f"keyframes: frame {max(keys)} is past the end of the clip ({source.num_frames} frames "
                            f"at {model.fps:g} fps from source frame {start_frame})")
    take = np.clip(keys, 0, source.num_frames - 1)
    poses = Motion(source.skeleton, model.fps, source.local_rotations[take], source.local_positions[take])
    return inbetween(model, poses, keys, **kwargs)


def inbetween_poses(model, poses, at, **kwargs) -> list[Motion]:
    """Every frame of ``poses`` is a key pose, placed at the output frame given in ``at``."""
    poses = _as_motion(poses)
    if len(at) != poses.num_frames:
        raise KeyframeError(f"at: {len(at)} frames given for the {poses.num_frames} poses in the file")
    return inbetween(model, poses, list(at), **kwargs)


JOB_KEYS = ("clip", "start_frame", "keyframes", "poses", "at", "out", "length", "seed")


def read_jobs(path) -> list[dict]:
    """A JSON job list for ``kinetween inbetween --jobs``: every job checked (keys, types, one source, an output,
    no output twice) before any runs. Raises KinetweenError naming the file and the job."""
    import json

    try:
        jobs = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, RecursionError, ValueError) as err:
        raise KinetweenError(f"{path}: cannot read the job list ({str(err)[:200]})") from None
    if not isinstance(jobs, list) or not all(isinstance(j, dict) for j in jobs):
        raise KinetweenError(f"{path}: expected a JSON list of objects")
    outs = set()
    for i, job in enumerate(jobs, start=1):
        where = f"{path}: job {i}"
        unknown = sorted(set(job) - set(JOB_KEYS))
        if unknown:
            raise KinetweenError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; expected {', '.join(JOB_KEYS)}")
        if bool(job.get("clip")) == bool(job.get("poses")):
            raise KinetweenError(f"{where}: give exactly one of clip (with keyframes) or poses (with at)")
        need = "keyframes" if job.get("clip") else "at"
        if job.get(need) is None:
            raise KinetweenError(f"{where}: {need} is required with {'clip' if need == 'keyframes' else 'poses'}")
        for key in ("clip", "poses", "out"):
            if job.get(key) is not None and not isinstance(job[key], str):
                raise KinetweenError(f"{where}: {key} must be a path string")
        for key in ("start_frame", "length", "seed"):
            if job.get(key) is not None and (isinstance(job[key], bool) or not isinstance(job[key], int)):
                raise KinetweenError(f"{where}: {key} must be an integer, got {job[key]!r}")
        for key in ("keyframes", "at"):
            v = job.get(key)
            if v is not None and not (isinstance(v, str) or (isinstance(v, list) and all(
                    isinstance(f, int) and not isinstance(f, bool) for f in v))):
                raise KinetweenError(f"{where}: {key} must be a frame list like \"0-9,40\" or a list of integers")
        if not job.get("out"):
            raise KinetweenError(f"{where}: out is required")
        if job["out"] in outs:
            raise KinetweenError(f"{where}: out {job['out']!r} is written by an earlier job too")
        outs.add(job["out"])
    return jobs


def run_inbetween_job(model, job: dict, *, defaults: dict | None = None, **kwargs) -> tuple[list[Motion], list[int]]:
    """One job ({clip, keyframes[, start_frame]} or {poses, at}, plus optional length and seed over ``defaults``)
    -> (motions, the output frames of the key poses). ``kwargs`` go to ``inbetween``."""
    from kinetween.diffusion.keyframes import parse_frame_spec

    defaults = defaults or {}
    kw = dict(kwargs, length=job.get("length", defaults.get("length")), seed=job.get("seed", defaults.get("seed", 0)))
    if job.get("poses"):
        if job.get("at") is None:
            raise KinetweenError(f"{job['poses']}: poses need at (the output frame of each pose)")
        at = parse_frame_spec(job["at"]) if isinstance(job["at"], str) else list(job["at"])
        return inbetween_poses(model, job["poses"], at, **kw), at
    if job.get("clip") is None or job.get("keyframes") is None:
        raise KinetweenError("inbetween: give clip with keyframes, or poses with at")
    keys = job["keyframes"]
    at = parse_frame_spec(keys) if isinstance(keys, str) else list(keys)
    start = job.get("start_frame") or 0
    return inbetween_clip(model, job["clip"], at, start_frame=int(start), **kw), at
