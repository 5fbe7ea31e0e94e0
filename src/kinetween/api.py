"""The Python API: load a model, in-between from key poses, stitch clips, read and write motions.

    import kinetween as kt
    model = kt.load_model()                       # the shipped model (or a checkpoint folder)
    clip = kt.load_bvh("walk.bvh")
    [out] = kt.inbetween_clip(model, clip, [0, 1, 2, 40])   # key poses: output frames 0-2 and 40
    kt.save_bvh(out, "walk_inbetween.bvh")
"""

from __future__ import annotations

from pathlib import Path

from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.motion import Motion
from kinetween.diffusion.keyframes import check_keyframes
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
        raise KeyframeError(f"--start-frame: {start_frame} is outside the clip's 0..{clip.num_frames - 1}")
    source = clip.slice(start_frame).resample(model.fps)
    length = kwargs.get("length") or max(model.window, max(keyframes) + 1)
    keys = check_keyframes(list(keyframes), length, what="--keyframes")
    if keys[-1] >= source.num_frames:
        raise KeyframeError(f"--keyframes: frame {keys[-1]} is past the end of the clip ({source.num_frames} frames "
                            f"at {model.fps:g} fps from source frame {start_frame})")
    poses = Motion(source.skeleton, model.fps, source.local_rotations[keys], source.local_positions[keys])
    return inbetween(model, poses, keys, **kwargs)


def inbetween_poses(model, poses, at, **kwargs) -> list[Motion]:
    """Every frame of ``poses`` is a key pose, placed at the output frame given in ``at``."""
    poses = _as_motion(poses)
    if len(at) != poses.num_frames:
        raise KeyframeError(f"--at: {len(at)} frames given for the {poses.num_frames} poses in the file")
    return inbetween(model, poses, list(at), **kwargs)
