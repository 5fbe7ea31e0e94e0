"""Stick-figure previews of motions: GIF / MP4 animations and PNG strips (matplotlib Agg, no screen).

``render_motion`` draws one motion, ``render_comparison`` several side by side; both check everything (format,
frame rate, length, highlight frames, values that cannot be drawn) before anything is written. The drawing is in
render_figure.py (our own orthographic camera on a 2D canvas), the encoding in render_write.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D

from kinetween.data.motion import Motion
from kinetween.errors import KinetweenError, KeyframeError
from kinetween.fileio import MAX_FPS, MAX_RENDER_FRAMES, MIN_FPS
from kinetween.render_figure import (BODY_RGB, DPI, ELEVATION_DEG, KEY_RGB, PANEL_PX, YAW_DEG,  # noqa: F401
                                     _canvas, _Figure, _grab, _Panel)
from kinetween.render_write import _write_frames

ANIMATION_EXTENSIONS = (".gif", ".mp4")
EXTENSIONS = ANIMATION_EXTENSIONS + (".png",)
GIF_MAX_DELAY_CS = 65535  # a GIF frame delay is a 16-bit count of centiseconds


def _check_extension(out_path, allowed=EXTENSIONS) -> str:
    ext = Path(out_path).suffix.lower()
    if ext not in allowed:
        raise KinetweenError(f"{out_path}: cannot render to {ext or 'a file without extension'!r}; "
                             f"use one of {', '.join(allowed)}")
    return ext


def check_render(out_path) -> str:
    """The preview format of ``out_path`` (.gif, .mp4 or .png), or KinetweenError naming the file."""
    return _check_extension(out_path)


def _check_motion(motion: Motion, out_path, fps, animated: bool) -> float:
    """The playback rate; KinetweenError (naming the output and a frame) for what cannot be drawn: a rate out of
    range, an animation longer than MAX_RENDER_FRAMES, values that are not finite or too large to project."""
    fps = float(motion.fps if fps is None else fps)
    if not (np.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise KinetweenError(f"{out_path}: cannot play at {fps:g} fps (from {MIN_FPS:g} to {MAX_FPS:g})")
    if animated and Path(out_path).suffix.lower() == ".gif" and 100.0 / fps > GIF_MAX_DELAY_CS - 1:
        raise KinetweenError(f"{out_path}: a GIF shows a frame for at most {GIF_MAX_DELAY_CS / 100:g} s, and at "
                             f"{fps:g} fps each is {1 / fps:g} s; render an .mp4, or at a higher --fps")
    if animated and motion.num_frames > MAX_RENDER_FRAMES:
        raise KinetweenError(f"{out_path}: {motion.num_frames} frames is longer than kinetween renders "
                             f"({MAX_RENDER_FRAMES}); render part of it, or at a lower --fps")
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(motion.local_positions) <= 1e7).all(axis=(1, 2)) | ~np.isfinite(motion.local_rotations).all(axis=(1, 2))
    if bad.any():
        raise KinetweenError(f"{out_path}: frame {int(np.argmax(bad))} has values that are not finite or beyond 1e7; "
                             f"cannot draw it")
    return fps


def _check_highlight(highlight, num_frames: int, what: str = "motion") -> frozenset[int]:
    frames = set()
    for f in highlight:
        f = int(f)
        if not 0 <= f < num_frames:
            raise KeyframeError(f"highlight frame {f} is out of range for a {num_frames}-frame {what}")
        frames.add(f)
    return frozenset(frames)


def strip_frames(num_frames: int, num_panels: int, highlight=()) -> list[int]:
    """Frames for a PNG strip: all highlighted frames if they fit, the rest spread out (farthest-point
    sampling from the frames already chosen); evenly spaced frames when the highlights do not fit."""
    n = min(num_panels, num_frames)
    hl = sorted(set(highlight))
    if len(hl) > n or not hl:
        return sorted(set(np.round(np.linspace(0, num_frames - 1, n)).astype(int).tolist()))
    chosen = list(hl)
    frames = np.arange(num_frames)
    while len(chosen) < n:
        dist = np.min(np.abs(frames[:, None] - np.array(chosen)[None]), axis=1)
        chosen.append(int(np.argmax(dist)))
    return sorted(chosen)


def render_motion(motion: Motion, out_path, highlight=(), num_panels: int = 8, title: str | None = None,
                  fps: float | None = None) -> None:
    """Draw ``motion`` as a stick figure to ``out_path``.

    ``.gif`` / ``.mp4``: one image per frame, played at ``fps`` (default: the motion's). ``.png``: a strip of
    ``num_panels`` frames side by side (highlighted frames always included when they fit). Frames in
    ``highlight`` (the key poses) are drawn in red. Raises KinetweenError for an unknown extension and
    KeyframeError for a highlight frame out of range, before anything is written.
    """
    ext = _check_extension(out_path)
    keys = _check_highlight(highlight, motion.num_frames)
    if motion.num_frames == 0:
        raise KinetweenError(f"{out_path}: the motion has no frames")
    if not 1 <= num_panels <= 64:
        raise KinetweenError(f"{out_path}: num_panels must be from 1 to 64, got {num_panels}")
    fps = _check_motion(motion, out_path, fps, ext != ".png")
    data = _Figure(motion)
    T = motion.num_frames
    if ext == ".png":
        picks = strip_frames(T, num_panels, keys)
        fig, canvas = _canvas(len(picks), 1, PANEL_PX)
        if title:
            fig.suptitle(title, fontsize=11, y=0.995)
        for i, t in enumerate(picks):
            panel = _Panel(fig, [i / len(picks), 0, 1 / len(picks), 1], data, data.height, None)
            panel.draw(t, t in keys, f"frame {t}")
        _write_frames(out_path, ext, [_grab(canvas)], fps)
        return
    fig, canvas = _canvas(1, 1, PANEL_PX)
    panel = _Panel(fig, [0, 0, 1, 1], data, data.height, title)
    frames = []
    for t in range(T):
        panel.draw(t, t in keys, f"{t + 1}/{T}")
        frames.append(_grab(canvas))
    _write_frames(out_path, ext, frames, fps)


def render_comparison(motions: list[Motion], labels: list[str], out_path, highlight=(), num_panels: int = 8,
                      fps: float | None = None) -> None:
    """Several motions side by side (e.g. interpolation vs model vs truth), each panel titled by its label.

    ``.gif`` / ``.mp4``: one image per frame of the longest motion (shorter ones hold their last frame).
    ``.png``: one row per motion, the same ``num_panels`` frames in each. All panels share one scale and the
    camera angle of the first motion so that the poses compare directly.
    """
    ext = _check_extension(out_path)
    motions = list(motions)
    labels = [str(x) for x in labels]
    if not motions:
        raise KinetweenError(f"{out_path}: no motions to compare")
    if len(labels) != len(motions):
        raise KinetweenError(f"{out_path}: {len(motions)} motions but {len(labels)} labels")
    rates = {float(m.fps) for m in motions}
    if len(rates) > 1:
        raise KinetweenError(f"{out_path}: motions differ in frame rate ({', '.join(f'{r:g}' for r in rates)} fps)")
    if min(m.num_frames for m in motions) == 0:
        raise KinetweenError(f"{out_path}: a motion has no frames")
    T = max(m.num_frames for m in motions)
    keys = _check_highlight(highlight, T, "comparison")
    if not 1 <= num_panels <= 64:
        raise KinetweenError(f"{out_path}: num_panels must be from 1 to 64, got {num_panels}")
    for m in motions:
        fps_checked = _check_motion(m, out_path, fps if fps is not None else motions[0].fps, ext != ".png")
    fps = fps_checked
    first = _Figure(motions[0])
    datas = [first] + [_Figure(m, right=first.right) for m in motions[1:]]
    scale = max(d.height for d in datas)
    n = len(motions)
    if ext == ".png":
        picks = strip_frames(T, num_panels, keys)
        fig, canvas = _canvas(len(picks), n, PANEL_PX)
        for r, (d, lab) in enumerate(zip(datas, labels)):
            for i, t in enumerate(picks):
                rect = [i / len(picks), 1 - (r + 1) / n, 1 / len(picks), 1 / n]
                _Panel(fig, rect, d, scale, lab if i == 0 else None).draw(t, t in keys, f"frame {t}")
        _write_frames(out_path, ext, [_grab(canvas)], fps)
        return
    fig, canvas = _canvas(n, 1, PANEL_PX)
    panels = [_Panel(fig, [i / n, 0, 1 / n, 1], d, scale, lab) for i, (d, lab) in enumerate(zip(datas, labels))]
    for i in range(1, n):
        fig.add_artist(Line2D([i / n, i / n], [0, 1], color="0.8", linewidth=1))
    frames = []
    for t in range(T):
        for p in panels:
            p.draw(t, t in keys, f"{t + 1}/{T}")
        frames.append(_grab(canvas))
    _write_frames(out_path, ext, frames, fps)
