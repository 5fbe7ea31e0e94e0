"""What a request to ``kinetween serve`` names, made into the library's arguments: its motions (a clip id or BVH
text), its sampling settings, its constraints, and another rig's mapping; and the skeleton a response describes.
Used by the routes (``app.py``) and the units of work (``work.py``), so neither imports the other."""

from __future__ import annotations

import re

from kinetween.config import SampleConfig, check_seed
from kinetween.data.bvh import read_bvh_text
from kinetween.data.motion import Motion
from kinetween.errors import KeyframeError, KinetweenError
from kinetween.server.clips import ClipNotFound, clean_label


def source(server, clip_id, text, what: str) -> tuple[Motion, str]:
    """The motion a request names: a clip id or BVH text (exactly one); (motion, its label for messages)."""
    if (clip_id is None) == (text is None):
        raise KinetweenError(f"{what}: give exactly one of a clip id (clip) or BVH text (motion)")
    if clip_id is not None:
        clip = server.clips.get(clip_id)
        return clip.motion, clip.name
    from kinetween.server.clips import check_servable

    motion = read_bvh_text(text, what)
    check_servable(motion, what)
    return motion, what


def sample_config(req) -> SampleConfig:
    check_seed(req.seed)
    return SampleConfig.from_options(sampler=req.sampler, num_inference_steps=req.num_inference_steps, eta=req.eta,
                                     noise_scale=getattr(req, "noise_scale", None),
                                     blend_frames=getattr(req, "blend_frames", None),
                                     plant_feet=getattr(req, "plant_feet", None),
                                     smooth_keys=getattr(req, "smooth_keys", None))


def rig_options(req) -> dict:
    """``map`` (a mapping file's JSON object, as ``kinetween map --out`` writes it) and ``reference_frame`` as
    keyword arguments of the library (``sampling.on_rig``), which checks them against the rig."""
    kw = {}
    if getattr(req, "map", None) is not None:
        if not isinstance(req.map, dict):
            raise KinetweenError("map: expected a rig mapping object (what `kinetween map CLIP --out map.json` "
                                 "writes)", param="map")
        kw["map"] = req.map
    if getattr(req, "reference_frame", None) is not None:
        kw["reference_frame"] = req.reference_frame
    return kw


def constraints(server, req) -> dict:
    """The request's constraints as keyword arguments of ``inbetween_clip`` / ``inbetween_poses``: ``joints``
    (jobs.job_joints: the job files' forms), ``path`` rows (checked by the library), ``path_clip`` -> ``path_from``
    (the clip's motion, on any rig that maps onto the model's body) and ``path_facing``, ``fix_feet``. Group names
    and frames are checked by the library."""
    from kinetween.api import path_from_rows
    from kinetween.jobs import job_joints

    kw = {}
    if req.joints is not None:
        kw["joints"] = job_joints({"joints": req.joints})
    if req.path is not None and req.path_clip is not None:
        raise KeyframeError("path: give path (rows of frame, x, z[, yaw]) or path_clip (a clip id), not both")
    if req.path_facing is not None and req.path_clip is None:
        raise KeyframeError("path_facing: goes with path_clip (path rows have a yaw column or not)")
    if req.path is not None:  # rows only: a string must never be opened as a file
        kw["path"] = path_from_rows(req.path, "path")
    if req.path_clip is not None:
        try:
            clip = server.clips.get(req.path_clip)
        except ClipNotFound as err:
            raise ClipNotFound(f"path_clip: {str(err).partition(': ')[2]}") from None
        if not clip.info(server.model)["maps_onto_model"]:  # its root is found through the model's body
            raise KeyframeError(f"path_clip: {clip.name} is not on the model's skeleton and does not map onto its "
                                f"body ({clip.rig_error}), so its root path cannot be read")
        kw["path_from"], kw["path_facing"] = clip.motion, req.path_facing is not False
    if req.fix_feet:
        kw["fix_feet"] = True
    return kw


def file_stem(label: str) -> str:
    """A download's file name without a motion extension ("walk.bvh" -> "walk")."""
    return re.sub(r"\.(bvh|glb|gltf)$", "", clean_label(label, "kinetween"), flags=re.IGNORECASE) or "kinetween"


def skeleton_json(skeleton, trajectory_joint: int = 0) -> dict:
    """Names, parents, and the trajectory joint: joints above it (a static ``joint_Root``) are not drawn."""
    return {"names": list(skeleton.names), "parents": [int(p) for p in skeleton.parents],
            "trajectory_joint": int(trajectory_joint)}
