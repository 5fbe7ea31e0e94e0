"""The generating requests of ``kinetween serve`` as units of work: checked (input and budget) before anything
runs, then run by the one worker (``jobs.py``) with a progress callback, then encoded a block at a time.

``inbetween_work(server, req)`` and ``stitch_work(server, req)`` take the request bodies of ``/api/inbetween`` and
``/api/stitch`` (also what ``POST /api/jobs`` carries) and return a ``Work``: its ``run(progress)`` makes the
response document, whose motions stay arrays (``MotionBody``) until ``iter_json`` writes them, so that a response
never exists as a Python list of floats at once.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Callable

import numpy as np

from kinetween.data.rig_mapping import is_body_skeleton
from kinetween.errors import KeyframeError, KinetweenError
from kinetween.server import limits

SEPARATORS = (",", ":")  # as Starlette's JSONResponse writes JSON
BLOCK_JOINT_FRAMES = 20_000  # joint frames of positions written at once


def dumps(value) -> str:
    return json.dumps(value, ensure_ascii=False, allow_nan=False, separators=SEPARATORS)


@dataclass(frozen=True)
class MotionBody:
    """A motion of a response: {"frames", "fps", "bvh": text or null, "positions": (T, J, 3) or null}."""

    motion: object
    bvh: bool = True
    positions: bool = True

    def chunks(self):
        from kinetween.data.bvh import iter_bvh
        from kinetween.data.kinematics import forward_kinematics

        m = self.motion
        yield f'{{"frames":{m.num_frames},"fps":{dumps(float(m.fps))},"bvh":'
        if self.bvh:
            yield '"'
            for text in iter_bvh(m):
                yield dumps(text)[1:-1]
            yield '"'
        else:
            yield "null"
        yield ',"positions":'
        if self.positions:
            step = max(1, BLOCK_JOINT_FRAMES // max(1, m.skeleton.num_joints))
            yield "["
            for a in range(0, m.num_frames, step):
                pos = forward_kinematics(m.local_rotations[a:a + step], m.local_positions[a:a + step],
                                         m.skeleton.parents)[1]
                if not np.isfinite(pos).all():
                    raise KinetweenError(f"positions: frame {a} or after has joint positions that are not finite")
                yield ("," if a else "") + dumps(np.round(pos, 3).tolist())[1:-1]
            yield "]"
        else:
            yield "null"
        yield "}"


def iter_json(doc: dict):
    """``doc`` as the JSON text ``JSONResponse(doc)`` would be, in pieces (bytes); its values may be MotionBody
    or lists of them."""
    yield b"{"
    for i, (key, value) in enumerate(doc.items()):
        yield (("," if i else "") + dumps(key) + ":").encode("utf-8")
        if isinstance(value, MotionBody):
            for piece in value.chunks():
                yield piece.encode("utf-8")
        elif isinstance(value, list) and value and all(isinstance(v, MotionBody) for v in value):
            yield b"["
            for j, body in enumerate(value):
                if j:
                    yield b","
                for piece in body.chunks():
                    yield piece.encode("utf-8")
            yield b"]"
        else:
            yield dumps(value).encode("utf-8")
    yield b"}"


def json_bytes(doc: dict) -> bytes:
    return b"".join(iter_json(doc))


@dataclass(frozen=True)
class Work:
    """One generating request, checked: ``run(progress)`` -> the response document (under the model lock);
    ``total``: the progress units it reports; ``size``: joint frames of its response."""

    kind: str
    total: int
    size: int
    run: Callable


def inbetween_work(server, req) -> Work:
    """POST /api/inbetween's body -> Work (the request checked and its budget too; KinetweenError otherwise)."""
    from kinetween.api import InbetweenRequest, check_fps, check_request, run_inbetween
    from kinetween.diffusion.keyframes import frame_list
    from kinetween.sampling.progress import inbetween_steps, model_steps, window_count
    from kinetween.server.inputs import constraints as request_constraints
    from kinetween.server.inputs import rig_options, sample_config, skeleton_json, source

    model = server.model
    if (req.keyframes is None) == (req.at is None):
        raise KeyframeError("keyframes: give exactly one of keyframes (poses taken at those frames) or at (the "
                            "output frame of each key pose)")
    if req.pose_frames is not None and req.at is None:
        raise KeyframeError("pose_frames: needs at (the output frame of each of those poses)")
    if req.at is not None and req.pose_frames is None and req.start_frame:
        raise KeyframeError("start_frame: does not go with at alone (every frame of the motion is a key pose)")
    fps = check_fps(req.fps, "fps") if req.fps is not None else None
    clip_form = req.keyframes is not None
    keys = frame_list(req.keyframes if clip_form else req.at, "keyframes" if clip_form else "at")
    check_request(keys, req.length, req.num_samples)
    length = req.length if req.length is not None else max(keys) + 1
    S = req.num_samples
    motion, label = source(server, req.clip, req.motion, "motion")
    if req.include_bvh or req.include_positions or fps is not None:  # otherwise the answer holds no frames
        limits.check_response(limits.resampled_frames(length, model.fps, fps), motion.skeleton.num_joints, S)
    cfg = sample_config(req)
    if req.method == "model":
        windows, steps = window_count(length, model.window, cfg.overlap), model_steps(model, cfg)
        limits.check_work(windows * steps * S, detail=f"{windows} windows x {steps} steps x {S} samples")
    constraints = request_constraints(server, req)
    rig = rig_options(req)
    on_body = not rig and is_body_skeleton(motion.skeleton, model.skeleton)
    if constraints.get("joints") is not None and on_body:  # group names, here rather than once the job runs
        from kinetween.sampling.constraints import key_feature_mask
        from kinetween.sampling.inbetween import check_skeleton_layout

        check_skeleton_layout(model, motion, "key poses")
        key_feature_mask(motion.skeleton, model.layout, keys, constraints["joints"])
    if not on_body:  # another rig: its mapping and reference frame checked now, not once the job runs
        from kinetween.sampling.on_rig import rig_context

        rig_context(model, motion, rig.get("map"), rig.get("reference_frame"), where=label)
    request = InbetweenRequest(
        clip=motion if clip_form else None, keyframes=req.keyframes, start_frame=req.start_frame,
        poses=None if clip_form else motion, at=req.at, pose_frames=req.pose_frames, length=req.length,
        num_samples=S, seed=req.seed, config=cfg, method=req.method, fps=fps, name=label, **constraints, **rig)

    def run(progress):
        warned: list[str] = []
        result, seconds = server.generate(lambda: run_inbetween(model, [request], progress=progress)[0], warned)
        motions, keys_out = result.motions, result.keyframes
        return {"fps": motions[0].fps, "frames": motions[0].num_frames, "keyframes": sorted(keys_out),
                "seed": req.seed, "method": req.method, "sampler": cfg.sampler,
                "num_inference_steps": cfg.num_inference_steps, "noise_scale": cfg.noise_scale,
                "seconds": round(seconds, 4), "warnings": warned,
                "skeleton": skeleton_json(motions[0].skeleton, motions[0].trajectory_joint()
                                          if not on_body else model.layout.trajectory_joint),
                "motions": [MotionBody(m, req.include_bvh, req.include_positions) for m in motions]}

    size = limits.resampled_frames(length, model.fps, fps) * motion.skeleton.num_joints * S
    if not (req.include_bvh or req.include_positions):
        size = 0
    return Work("inbetween", inbetween_steps(model, length, S, cfg, req.method), size, run)


def stitch_work(server, req) -> Work:
    """POST /api/stitch's body -> Work, checked as ``inbetween_work`` checks."""
    from kinetween.api import stitch as stitch_clips
    from kinetween.sampling.stitch import stitch_steps
    from kinetween.server.inputs import rig_options, sample_config, skeleton_json, source

    if len(req.clips) < 2:
        raise KinetweenError(f"clips: stitching needs two or more clips, got {len(req.clips)}")
    limits.check_stitch_clips(len(req.clips))
    motions = [source(server, c.clip, c.motion, f"clip {i}")[0] for i, c in enumerate(req.clips, start=1)]
    cfg = sample_config(req)
    frames = [m.num_frames for m in motions]
    total, size = 0, 0
    if 1 <= req.transition <= 1_000_000 and 1 <= req.context <= 1_000:  # otherwise the library refuses them
        out_frames = sum(frames) + req.transition * (len(motions) - 1)
        if req.include_bvh or req.include_positions:
            size = out_frames * motions[0].skeleton.num_joints
            limits.check_response(out_frames, motions[0].skeleton.num_joints)
        total = stitch_steps(server.model, frames, motions[0].fps, req.transition, req.context, cfg, req.method)
        if req.method == "model":
            limits.check_work(total, detail=f"{len(motions) - 1} transitions")

    def run(progress):
        out, seconds = server.generate(lambda: stitch_clips(
            server.model, motions, transition=req.transition, context=req.context, keep_placement=req.keep_placement,
            seed=req.seed, config=cfg, method=req.method, progress=progress, **rig_options(req)))
        spans, start = [], 0
        for m in motions[:-1]:
            start += m.num_frames
            spans.append([start, start + req.transition - 1])
            start += req.transition
        return {"fps": out.fps, "frames": out.num_frames, "transitions": spans, "seed": req.seed,
                "method": req.method, "seconds": round(seconds, 4),
                "skeleton": skeleton_json(out.skeleton, out.trajectory_joint()),
                "motion": MotionBody(out, req.include_bvh, req.include_positions)}

    return Work("stitch", total, size, run)
