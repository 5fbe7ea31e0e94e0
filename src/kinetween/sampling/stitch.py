"""Stitching: join clips with generated transitions.

The last ``context`` frames of each clip and the first ``context`` of the next are key poses; the model fills
the ``transition`` frames between them. The output is the whole of A, the transition, the whole of B, and so on,
at the clips' frame rate, with A unchanged.

Placement (unless ``keep_placement``): each next clip is turned about the vertical axis so that its first frame
faces the way the previous clip's last frame faces, and moved so that its first frame's ground position is where
the previous clip would be after the transition at its final ground velocity (the mean of its last 0.3 s).
"""

from __future__ import annotations

import numpy as np

from kinetween.data.features import (CanonicalFrame, facing_yaw, features_to_motion,
                                     motion_to_features, reframe)
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion
from kinetween.errors import KeyframeError
from kinetween.sampling.inbetween import SampleConfig, check_skeleton, inbetween

WORLD = CanonicalFrame(0.0, np.zeros(3))


def _layout_for(model, motion: Motion):
    import dataclasses

    return dataclasses.replace(model.layout, static_rotations=motion.local_rotations[0].copy(),
                               local_positions=motion.local_positions.mean(axis=0))


def _ground_state(motion: Motion, layout, frame: int):
    g_rot, g_pos = forward_kinematics(motion.local_rotations[frame:frame + 1], motion.local_positions[frame:frame + 1],
                                      motion.skeleton.parents)
    yaw = float(facing_yaw(g_pos, g_rot[:, layout.trajectory_joint], layout)[0])
    p = g_pos[0, layout.trajectory_joint].copy()
    p[1] = 0.0
    return p, yaw


def place_after(prev: Motion, nxt: Motion, layout, gap_s: float) -> Motion:
    """``nxt`` turned and moved to continue from the end of ``prev`` (see the module docstring)."""
    p_end, yaw_end = _ground_state(prev, layout, prev.num_frames - 1)
    k = max(1, min(prev.num_frames - 1, int(round(0.3 * prev.fps))))
    p_before, _ = _ground_state(prev, layout, prev.num_frames - 1 - k)
    velocity = (p_end - p_before) * prev.fps / k
    p_start, yaw_start = _ground_state(nxt, layout, 0)
    turn = yaw_end - yaw_start
    world = motion_to_features(nxt, layout, WORLD).astype(np.float64)
    moved = reframe(world, np.float64(-turn), p_start)  # R(turn) (p - p_start)
    moved[:, :3] += p_end + velocity * gap_s
    out = features_to_motion(moved, layout, nxt.skeleton, nxt.fps, WORLD)
    return out


def stitch(model, clips: list[Motion], *, transition: int, context: int = 10, keep_placement: bool = False,
           seed: int = 0, config: SampleConfig = SampleConfig(), method: str = "model", device: str = "cpu") -> Motion:
    """Join ``clips`` (same skeleton and fps) with ``transition`` generated frames between each pair."""
    if len(clips) < 2:
        raise KeyframeError("stitch: give at least two clips")
    if transition < 1:
        raise KeyframeError(f"--transition: must be >= 1, got {transition}")
    fps = clips[0].fps
    for i, c in enumerate(clips):
        check_skeleton(model, c, f"clip {i + 1}")
        if abs(c.fps - fps) > 1e-6:
            raise KeyframeError(f"clip {i + 1} is at {c.fps:g} fps, clip 1 at {fps:g}: resample them to one rate")
    gap_frames = int(round((transition + 1) * model.fps / fps))  # model frames from A's end to B's start
    if 2 * context > model.max_keyframes:
        raise KeyframeError(f"--context: {context} frames on each side is more than the model's "
                            f"{model.max_keyframes} key frames allow")
    if gap_frames < 2:
        raise KeyframeError(f"--transition: {transition} frames at {fps:g} fps is shorter than one frame at the "
                            f"model's {model.fps:g} fps")
    out = clips[0]
    for i, nxt in enumerate(clips[1:], start=1):
        layout = _layout_for(model, out)
        if not keep_placement:
            nxt = place_after(out, nxt, layout, (transition + 1) / fps)
        dt = 1.0 / model.fps
        a_end, b_len = out.duration - 1.0 / fps, nxt.duration - 1.0 / fps
        ka = min(context, int(a_end * model.fps) + 1)
        kb = min(context, int(b_len * model.fps) + 1)
        tail = out.at_times(a_end - dt * np.arange(ka - 1, -1, -1))
        head = nxt.at_times(dt * np.arange(kb))
        poses = Motion(out.skeleton, model.fps, np.concatenate([tail.local_rotations, head.local_rotations]),
                       np.concatenate([tail.local_positions, head.local_positions]))
        at = list(range(ka)) + [ka - 1 + gap_frames + j for j in range(kb)]
        gen = inbetween(model, poses, at, length=at[-1] + 1, num_samples=1, seed=seed + i, config=config,
                        method=method, device=device)[0]
        # Back to the clips' rate: transition frame j sits (j + 1) / fps after A's last frame.
        times = (ka - 1) * dt + (np.arange(transition) + 1) / fps * (gap_frames * dt) / ((transition + 1) / fps)
        mid = gen.at_times(times, fps)
        out = Motion(out.skeleton, fps,
                     np.concatenate([out.local_rotations, mid.local_rotations, nxt.local_rotations]),
                     np.concatenate([out.local_positions, mid.local_positions, nxt.local_positions]))
    return out
