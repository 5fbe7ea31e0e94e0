"""Stitching: join clips with generated transitions.

The output is the whole of A, ``transition`` new frames, the whole of B, and so on, at the clips' frame rate,
with A unchanged and B changed only by its placement. B's first frame comes ``(transition + 1) / fps`` seconds
after A's last.

Placement (unless ``keep_placement``): each next clip is turned about the vertical axis so that its first frame
faces the way the previous clip's last frame faces, and moved so that its first frame's ground position is
where a body whose ground velocity changes evenly from A's exit velocity to B's entry velocity (each the mean
over 0.3 s at the clip's end / start; B's turned with B) would be after the gap: A's last position plus the gap
times the mean of the two velocities. The distance is covered at the mean of the two speeds and the change of
direction is spread over the transition, instead of B being put where A would be at A's own speed.

Transition (``method="model"``), measured on the validation split (README "Stitching"):
1. the last ``context`` model frames of A (at the model's rate, ending on A's last frame) and ``context`` of B
   (from the first model frame at or after B's first frame; B is sampled at that offset, so the timeline is
   exact) are key poses; the model generates the frames between;
2. the generated frames are smoothed (``SMOOTH_HZ``): the model's frames are about twice as jerky as real motion
   at 15 fps, which no interpolant can turn into even 30 fps accelerations;
3. they are interpolated to the clips' rate (``data.motion.interpolate_poses``);
4. each seam is blended: an offset that gives the transition the clip's pose, velocity and acceleration at the
   seam (the clip's frame there; velocity and acceleration of a least-squares quadratic through the clip's
   ``SEAM_FRAMES`` frames at its own rate) and dies out over ``BLEND_S`` seconds (a quintic
   Hermite polynomial, ``scipy.interpolate.BPoly.from_derivatives``) is added, on local translations and
   sign-aligned quaternions (renormalised). The model's key-pose conditioning at 15 fps does not give a
   continuous velocity by itself.
Baselines at the clips' rate with the same placement: ``interpolation`` (lerp/slerp from A's last frame to B's
first) and ``crossfade`` (A's last pose carried on at A's exit velocity blended into B's first pose carried back
at B's entry velocity, smoothstep weights). ``zero-velocity`` goes through the model path.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from kinetween.data.features import (CanonicalFrame, facing_yaw, features_to_motion,
                                     motion_to_features, to_frame)
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion, _continuous_quats, interpolate_poses
from kinetween.data.rotations import quat_slerp
from kinetween.errors import KeyframeError
from kinetween.sampling.inbetween import SampleConfig, check_skeleton, inbetween
from kinetween.sampling.progress import counter_for, inbetween_steps

WORLD = CanonicalFrame(0.0, np.zeros(3))
VELOCITY_SECONDS = 0.3  # exit / entry velocities: the mean over this long at the end of A / start of B
SEAM_FRAMES = 5  # frames of each clip (at its own rate) whose least-squares quadratic gives its velocity and
# acceleration at a seam (README "Stitching": 5 chosen on the validation split over 4 with an exact cubic, 6 and 8)
SMOOTH_HZ = 3.0  # smoothing of the generated frames (README "Stitching": chosen on the validation split)
BLEND_S = 0.5  # seconds over which each seam's correction dies out (capped at the gap)
CLIP_RATE_METHODS = ("interpolation", "crossfade")
STITCH_METHODS = ("model", "zero-velocity", *CLIP_RATE_METHODS)

__all__ = ["stitch", "place_after", "transition_between", "exit_velocity", "entry_velocity", "STITCH_METHODS"]


def _layout_for(layout, motion: Motion):
    return dataclasses.replace(layout, static_rotations=motion.local_rotations[0].copy(),
                               local_positions=motion.local_positions.mean(axis=0))


def _ground_track(motion: Motion, layout, frames):
    """Ground positions (n, 3), up component 0, and facing yaws (n,) of the trajectory joint at ``frames``."""
    frames = list(frames)
    g_rot, g_pos = forward_kinematics(motion.local_rotations[frames], motion.local_positions[frames],
                                      motion.skeleton.parents)
    yaw = facing_yaw(g_pos, g_rot[:, layout.trajectory_joint], layout)
    p = g_pos[:, layout.trajectory_joint].copy()
    p[:, 1] = 0.0
    return p, yaw


def _velocity_span(motion: Motion) -> int:
    return max(1, min(motion.num_frames - 1, int(round(VELOCITY_SECONDS * motion.fps))))


def exit_velocity(motion: Motion, layout) -> np.ndarray:
    """(3,) mean ground velocity (units/s) of the trajectory joint over the last ``VELOCITY_SECONDS``."""
    if motion.num_frames < 2:
        return np.zeros(3)
    k = _velocity_span(motion)
    p, _ = _ground_track(motion, layout, [motion.num_frames - 1 - k, motion.num_frames - 1])
    return (p[1] - p[0]) * motion.fps / k


def entry_velocity(motion: Motion, layout) -> np.ndarray:
    """(3,) mean ground velocity (units/s) of the trajectory joint over the first ``VELOCITY_SECONDS``."""
    if motion.num_frames < 2:
        return np.zeros(3)
    k = _velocity_span(motion)
    p, _ = _ground_track(motion, layout, [0, k])
    return (p[1] - p[0]) * motion.fps / k


def _yaw_matrix(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def place_after(prev: Motion, nxt: Motion, layout, gap_s: float) -> Motion:
    """``nxt`` turned to face the way ``prev`` ends facing and moved so its first frame is on the ground where
    a body going from ``prev``'s exit velocity to ``nxt``'s (turned) entry velocity at an even rate is
    ``gap_s`` seconds after ``prev``'s last frame (see the module docstring)."""
    p_end, yaw_end = (a[0] for a in _ground_track(prev, layout, [prev.num_frames - 1]))
    p_start, yaw_start = (a[0] for a in _ground_track(nxt, layout, [0]))
    turn = float(yaw_end - yaw_start)
    v_exit = exit_velocity(prev, layout)
    v_entry = _yaw_matrix(turn) @ entry_velocity(nxt, layout)
    world = motion_to_features(nxt, layout, WORLD).astype(np.float64)
    moved = to_frame(world, CanonicalFrame(np.float64(-turn), p_start))  # R(turn) (p - p_start)
    moved[:, :3] += p_end + gap_s * 0.5 * (v_exit + v_entry)
    placed = features_to_motion(moved, layout, nxt.skeleton, nxt.fps, WORLD)
    # Only the trajectory joint moves; every other channel stays B's own, bit for bit.
    rot, pos, traj = nxt.local_rotations.copy(), nxt.local_positions.copy(), layout.trajectory_joint
    rot[:, traj], pos[:, traj] = placed.local_rotations[:, traj], placed.local_positions[:, traj]
    return nxt.with_frames(rot, pos)


def _check(model, clips, transition, context, method, layout=None):
    if len(clips) < 2:
        raise KeyframeError("stitch: give at least two clips")
    if transition < 1:
        raise KeyframeError(f"transition: must be >= 1, got {transition}")
    if method not in STITCH_METHODS:
        raise KeyframeError(f"method: unknown stitching method {method!r}; expected one of {', '.join(STITCH_METHODS)}")
    if model is None and method not in CLIP_RATE_METHODS:
        raise KeyframeError(f"method: {method!r} needs a model")
    if model is None and layout is None:
        raise KeyframeError("stitch: without a model, give the layout (a FeatureLayout) for the conventions")
    fps = clips[0].fps
    for i, c in enumerate(clips):
        if model is not None:
            check_skeleton(model, c, f"clip {i + 1}")
        if abs(c.fps - fps) > 1e-6:
            raise KeyframeError(f"clip {i + 1} is at {c.fps:g} fps, clip 1 at {fps:g}: resample them to one rate")
    if model is not None and method not in CLIP_RATE_METHODS:
        if 2 * context > model.max_keyframes:
            raise KeyframeError(f"context: {context} frames on each side is more than the model's "
                                f"{model.max_keyframes} key frames allow")
        if _model_gap(transition, fps, model.fps) < 2:
            raise KeyframeError(f"transition: {transition} frames at {fps:g} fps is shorter than one frame at the "
                                f"model's {model.fps:g} fps")


def _model_gap(transition: int, fps: float, model_fps: float) -> int:
    """Model frames from A's last frame to the first model frame at or after B's first frame."""
    return int(np.ceil((transition + 1) * model_fps / fps - 1e-6))


def stitch(model, clips: list[Motion], *, transition: int, context: int = 10, keep_placement: bool = False,
           seed: int = 0, config: SampleConfig = SampleConfig(), method: str = "model", device: str = "cpu",
           layout=None, progress=None) -> Motion:
    """Join ``clips`` (same skeleton and fps) with ``transition`` new frames between each pair (module docstring).

    ``method``: "model", or a baseline ("interpolation", "crossfade", "zero-velocity"). ``model`` may be None for
    the clip-rate baselines when ``layout`` (a FeatureLayout) is given. ``progress(done, total)``: after every
    denoising step of every transition's windows (``sampling/progress.py``; it may raise ``Cancelled``)."""
    _check(model, clips, transition, context, method, layout)
    total = stitch_steps(model, [c.num_frames for c in clips], clips[0].fps, transition, context, config, method)
    counter = counter_for(progress, total)
    base = layout if layout is not None else model.layout
    fps = clips[0].fps
    gap_s = (transition + 1) / fps
    out = clips[0]
    for i, nxt in enumerate(clips[1:], start=1):
        lay = _layout_for(base, out)
        if not keep_placement:
            nxt = place_after(out, nxt, lay, gap_s)
        mid = transition_between(model, out, nxt, transition=transition, context=context, seed=seed + i,
                                 config=config, method=method, device=device, layout=lay, progress=counter)
        out = Motion(out.skeleton, fps,
                     np.concatenate([out.local_rotations, mid.local_rotations, nxt.local_rotations]),
                     np.concatenate([out.local_positions, mid.local_positions, nxt.local_positions]))
    return out


def transition_between(model, a: Motion, b: Motion, *, transition: int, context: int = 10, seed: int = 0,
                       config: SampleConfig = SampleConfig(), method: str = "model", device: str = "cpu",
                       layout=None, smooth_hz: float | None = SMOOTH_HZ, blend_s: float = BLEND_S,
                       order: int = 2, progress=None) -> Motion:
    """The ``transition`` frames (at ``a.fps``) between ``a`` and ``b`` as they are placed (b starts
    ``(transition + 1) / fps`` seconds after a's last frame). Model path: generate at the model's rate, smooth
    the generated frames (``smooth_hz``; None: not at all), interpolate them to the clips' rate, and blend each
    seam over ``blend_s`` seconds (0: no blend) with an offset matching the clip's pose and velocity (``order``
    1) and acceleration (``order`` 2) there (module docstring)."""
    fps = a.fps
    gap_s = (transition + 1) / fps
    times = (np.arange(transition) + 1) / fps  # after A's last frame
    lay = layout if layout is not None else _layout_for(model.layout, a)
    if method == "interpolation":
        return _interpolation(a, b, times / gap_s)
    if method == "crossfade":
        return _crossfade(a, b, lay, times, gap_s)
    t_g, r_g, p_g = _generate(model, a, b, gap_s, context, seed, config, method, device, progress)
    if smooth_hz:
        r_g, p_g = _smooth(t_g, r_g, p_g, smooth_hz)

    def base(t):
        return interpolate_poses(t_g, r_g, p_g, t)

    if blend_s > 0:
        r, p = _seam_blend(base, a, b, times, gap_s, min(blend_s, gap_s), order)
    else:
        r, p = base(times)
    return Motion(a.skeleton, fps, r, p)


EPS = 1e-3  # seconds: step of the finite differences that give the seams' velocities and accelerations


def _channels(rot, pos, ref):
    """(N, J, 4), (N, J, 3) -> (N, J*7): quaternions on the hemisphere of ``ref`` (J, 4), then translations."""
    if ref is not None:
        rot = rot * np.where(np.sum(rot * ref, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    return np.concatenate([rot.reshape(len(rot), -1), pos.reshape(len(pos), -1)], axis=1)


def _smooth(t, rot, pos, cutoff_hz):
    """A cubic smoothing spline (``scipy.interpolate.make_smoothing_spline``) through the frames at times ``t``,
    read back at ``t``. Its penalty weight 1 / (h (2 pi f)^4), h the frame spacing, halves a sinusoid of about
    ``cutoff_hz`` (at 15 fps and 3 Hz: 0.99 of 1 Hz kept, 0.83 of 2 Hz, 0.05 of 7.5 Hz)."""
    if len(t) < 5:
        return rot, pos
    from scipy.interpolate import make_smoothing_spline

    h = float(np.mean(np.diff(t)))
    x = _channels(_continuous_quats(rot), pos, None)
    moving = np.flatnonzero(np.ptp(x, axis=0) > 1e-12)
    if len(moving):
        lam = 1.0 / (h * (2 * np.pi * cutoff_hz) ** 4)
        x[:, moving] = make_smoothing_spline(t, x[:, moving], lam=lam)(t)
    return _unchannels(x, rot.shape[1])


def _unchannels(x, J):
    rot = x[:, :4 * J].reshape(len(x), J, 4)
    rot = rot / np.maximum(np.linalg.norm(rot, axis=-1, keepdims=True), 1e-12)
    return rot, x[:, 4 * J:].reshape(len(x), J, 3).copy()


def _derivatives(f, t0):
    """Value, first and second derivative of the smooth channel curve ``f`` at ``t0`` (central differences)."""
    fm, f0, fp = f(np.array([t0 - EPS, t0, t0 + EPS]))
    return f0, (fp - fm) / (2 * EPS), (fp - 2 * f0 + fm) / EPS ** 2


def _clip_state(t, y, edge):
    """The clip's channels ``y`` (n, C) at times ``t`` -> (its frame at ``edge``, the velocity and acceleration
    there of a least-squares quadratic through the n frames): robust to a single jittery frame at the edge."""
    deg = min(2, len(t) - 1)
    if deg < 1:
        return y[edge], np.zeros_like(y[edge]), np.zeros_like(y[edge])
    coef = np.polynomial.polynomial.polyfit(t, y, deg)
    acc = 2 * coef[2] if deg == 2 else np.zeros_like(coef[1])
    return y[edge], coef[1] + acc * t[edge], acc


def _seam_blend(base, a: Motion, b: Motion, times, gap_s, tau, order):
    """``base`` (times -> poses) corrected by one decaying offset per seam so that the transition starts with
    A's pose, velocity (and with ``order`` 2, acceleration) at A's last frame and ends with B's at B's first; each
    offset is a Hermite polynomial (``scipy.interpolate.BPoly.from_derivatives``) that reaches zero, with zero
    derivatives, ``tau`` seconds into the transition."""
    J = a.skeleton.num_joints
    r0, p0 = base(times)
    r0 = _continuous_quats(r0)
    x = _channels(r0, p0, None)
    k = min(SEAM_FRAMES, a.num_frames), min(SEAM_FRAMES, b.num_frames)
    ta = (np.arange(k[0]) - (k[0] - 1)) / a.fps
    tb = np.arange(k[1]) / b.fps
    seams = ((a.local_rotations[-k[0]:], a.local_positions[-k[0]:], ta, 0.0, -1, times, r0[0]),
             (b.local_rotations[:k[1]], b.local_positions[:k[1]], tb, gap_s, 1, gap_s - times, r0[-1]))
    for rot, pos, t_clip, t_gen, side, s, ref in seams:
        c = _clip_state(t_clip, _channels(rot, pos, ref), -1 if side < 0 else 0)
        g = _derivatives(lambda t: _channels(*base(t), ref), t_gen)
        # Offsets in the seam's own time s (increasing into the transition): velocity changes sign at B's seam.
        e = [c[0] - g[0], -side * (c[1] - g[1]), c[2] - g[2]][:order + 1]
        x += _hermite_offset(e, [tau] * len(e), s)
    return _unchannels(x, J)


def _hermite_offset(e, taus, s):
    """sum_k e[k] * basis_k(s), basis_k the polynomial of degree 2 len(e) - 1 whose k-th derivative is 1 and other
    derivatives up to len(e) - 1 are 0 at s = 0, and that reaches zero with zero derivatives at s = taus[k] (zero
    past it): an offset with derivatives e at the seam that dies out. e: list of (C,) arrays; s: (N,) -> (N, C)."""
    from scipy.interpolate import BPoly

    n = len(e)
    out = np.zeros((len(s), len(e[0])))
    for k in range(n):
        inside = (s >= 0) & (s < taus[k])
        unit = [0.0] * n
        unit[k] = 1.0
        basis = BPoly.from_derivatives([0.0, taus[k]], [unit, [0.0] * n])
        out[inside] += basis(s[inside])[:, None] * e[k][None, :]
    return out


def _key_counts(model_fps, a_frames, b_frames, fps, gap_s, context):
    """(key frames taken from A's end, from B's start, model frames from A's last to B's first key, B's own time
    at its first key) of one transition's generated window."""
    dt = 1.0 / model_fps
    n_gap = int(np.ceil(gap_s / dt - 1e-6))
    a_end = (a_frames - 1) / fps
    b_len = (b_frames - 1) / fps
    offset = n_gap * dt - gap_s  # B's own time at its first key frame
    ka = min(context, int(np.floor(a_end / dt + 1e-6)) + 1)
    kb = max(1, min(context, int(np.floor((b_len - offset) / dt + 1e-6)) + 1))
    return ka, kb, n_gap, offset


def stitch_steps(model, clip_frames, fps, transition, context, config, method) -> int:
    """The ``total`` that ``stitch`` reports for clips of ``clip_frames`` frames at ``fps``: the denoising steps
    of every transition's windows (``progress.inbetween_steps``); 0 for the clip-rate baselines."""
    if method in ("interpolation", "crossfade") or model is None:
        return 0
    gap_s, total, a_frames = (transition + 1) / fps, 0, clip_frames[0]
    for b_frames in clip_frames[1:]:
        ka, kb, n_gap, _ = _key_counts(model.fps, a_frames, b_frames, fps, gap_s, context)
        total += inbetween_steps(model, ka + n_gap + kb - 1, 1, config, method)
        a_frames += transition + b_frames
    return total


def _generate(model, a: Motion, b: Motion, gap_s, context, seed, config, method, device, progress=None):
    """Generate at the model's rate through A's last and B's first ``context`` model frames -> (times after A's
    last frame, rotations, translations) of every frame of the generated window."""
    dt = 1.0 / model.fps
    ka, kb, n_gap, offset = _key_counts(model.fps, a.num_frames, b.num_frames, a.fps, gap_s, context)
    a_end = (a.num_frames - 1) / a.fps
    tail = a.at_times(a_end - dt * np.arange(ka - 1, -1, -1))
    head = b.at_times(offset + dt * np.arange(kb))
    poses = Motion(a.skeleton, model.fps, np.concatenate([tail.local_rotations, head.local_rotations]),
                   np.concatenate([tail.local_positions, head.local_positions]))
    at = list(range(ka)) + [ka - 1 + n_gap + j for j in range(kb)]
    gen = inbetween(model, poses, at, length=at[-1] + 1, num_samples=1, seed=seed, config=config, method=method,
                    device=device, progress=progress)[0]
    return (np.arange(gen.num_frames) - (ka - 1)) * dt, gen.local_rotations, gen.local_positions


def _interpolation(a: Motion, b: Motion, w: np.ndarray) -> Motion:
    """Lerp of every translation, slerp of every rotation from A's last frame to B's first, weights ``w``."""
    J = a.skeleton.num_joints
    q0, q1 = a.local_rotations[-1], b.local_rotations[0]
    rot = quat_slerp(np.repeat(q0[None], len(w), axis=0), np.repeat(q1[None], len(w), axis=0),
                     np.repeat(w[:, None], J, axis=1))
    pos = a.local_positions[-1] * (1 - w[:, None, None]) + b.local_positions[0] * w[:, None, None]
    return Motion(a.skeleton, a.fps, np.ascontiguousarray(rot), pos)


def _crossfade(a: Motion, b: Motion, layout, times: np.ndarray, gap_s: float) -> Motion:
    """A's last pose moving on at A's exit velocity, crossfaded (smoothstep) into B's first pose moving back from
    B's start at B's entry velocity; rotations slerped with the same weights."""
    w = times / gap_s
    s = w * w * (3 - 2 * w)
    base = _interpolation(a, b, s)
    traj = layout.trajectory_joint
    parent = a.skeleton.parents[traj]
    v_a, v_b = exit_velocity(a, layout), entry_velocity(b, layout)
    if parent >= 0:  # ground velocities are global; the trajectory joint's translation is in its parent's frame
        pr, _ = forward_kinematics(a.local_rotations[-1:], a.local_positions[-1:], a.skeleton.parents)
        v_a, v_b = v_a @ pr[0, parent], v_b @ pr[0, parent]
    pa = a.local_positions[-1, traj] + times[:, None] * v_a
    pb = b.local_positions[0, traj] - (gap_s - times)[:, None] * v_b
    pos = base.local_positions.copy()
    pos[:, traj] = pa * (1 - s[:, None]) + pb * s[:, None]
    return Motion(a.skeleton, a.fps, base.local_rotations, pos)
