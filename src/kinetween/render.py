"""Stick-figure previews of motions: GIF / MP4 animations and PNG strips (matplotlib Agg, no screen).

The figure is a 2D matplotlib canvas with our own orthographic camera (a 3/4 view from slightly above) rather
than mplot3d: projecting with numpy and updating a few ``LineCollection``s per frame is several times faster.
Scale adapts to the skeleton (its height sets the view size and the ground grid spacing); the camera follows a
smoothed copy of the trajectory joint so that the figure stays centred while the grid shows the travel.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.transforms import Affine2D

from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion
from kinetween.errors import KinetweenError, KeyframeError, write_error
from kinetween.fileio import MAX_FPS, MAX_RENDER_FRAMES, MIN_FPS, atomic_path

ANIMATION_EXTENSIONS = (".gif", ".mp4")
EXTENSIONS = ANIMATION_EXTENSIONS + (".png",)
GIF_MAX_DELAY_CS = 65535  # a GIF frame delay is a 16-bit count of centiseconds
PANEL_PX = 320
DPI = 100
KEY_RGB = np.array([0.84, 0.10, 0.11])      # highlighted (key) poses
BODY_RGB = np.array([0.20, 0.28, 0.40])     # everything else: a dark slate, never red-dominant
ELEVATION_DEG = 20.0                          # camera looks this much downwards
YAW_DEG = 30.0                                # travel direction turned this much away from the image plane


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


class _Figure:
    """What one motion needs for drawing: its bone segments per frame, the camera path and the scale.

    Bones run from a joint to each child (and to its End Sites) but only below the trajectory joint, so a static
    ``joint_Root`` left at the origin does not draw a long line to the hips.
    """

    def __init__(self, motion: Motion, right: np.ndarray | None = None):
        sk = motion.skeleton
        g_rot, g_pos = forward_kinematics(motion.local_rotations, motion.local_positions, sk.parents)
        traj = motion.trajectory_joint()
        under = np.zeros(sk.num_joints, bool)
        under[traj] = True
        for j, p in enumerate(sk.parents):
            if p >= 0 and under[p]:
                under[j] = True
        a = [j for j, p in enumerate(sk.parents) if p >= 0 and under[p]]
        starts = g_pos[:, [sk.parents[j] for j in a]]
        ends = g_pos[:, a]
        sites = [j for j in sorted(sk.end_sites) if under[j]]
        if sites:
            off = np.stack([sk.end_sites[j] for j in sites])
            tip = g_pos[:, sites] + np.einsum("tjab,jb->tja", g_rot[:, sites], off)
            starts = np.concatenate([starts, g_pos[:, sites]], axis=1)
            ends = np.concatenate([ends, tip], axis=1)
        self.segments = np.stack([starts, ends], axis=2)            # (T, S, 2, 3)
        body = g_pos[:, under] if under.any() else g_pos
        extent = np.ptp(body, axis=1).max(axis=1)                   # largest bounding-box side per frame
        self.height = float(max(np.percentile(extent, 90), 1e-6))
        # The ground: y = 0 (the shared data's floor) unless the body never comes near it, then its lowest points.
        lowest = body[..., 1].min(axis=1)
        self.ground = 0.0 if abs(np.percentile(lowest, 5)) < 0.25 * self.height else float(np.percentile(lowest, 5))
        root = g_pos[:, traj]
        self.camera = _smooth(root, sigma=max(motion.fps * 0.4, 1.0))   # (T, 3)
        # The view's vertical centre follows the root's height over the ground (jumps, falls), smoothed.
        self.lift = self.camera[:, 1] - self.ground
        self.right = _travel_right(root, self.height) if right is None else right
        self.num_frames = motion.num_frames


def _smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along time: the camera drifts with the root instead of shaking. The ends are padded by
    point reflection, which keeps a steady walk or run centred at the start and end instead of lagging."""
    T = len(x)
    if T < 2:
        return x.copy()
    r = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    i = np.minimum(np.arange(1, r + 1), T - 1)
    head = 2 * x[0] - x[i[::-1]]
    tail = 2 * x[-1] - x[T - 1 - i]
    padded = np.concatenate([head, x, tail])
    return np.stack([np.convolve(padded[:, d], k, mode="valid") for d in range(x.shape[1])], axis=1)


def _travel_right(root: np.ndarray, height: float) -> np.ndarray:
    """The camera's right vector (horizontal): the main travel direction turned by YAW_DEG, so a walk goes
    left-to-right at a 3/4 angle. A motion that stays in place gets a fixed 3/4 view."""
    d = root[-1, [0, 2]] - root[0, [0, 2]]
    if np.linalg.norm(d) < 0.3 * height:
        d = np.array([1.0, 0.0])
    d = d / np.linalg.norm(d)
    a = np.radians(YAW_DEG)
    x, z = d[0] * np.cos(a) - d[1] * np.sin(a), d[0] * np.sin(a) + d[1] * np.cos(a)
    return np.array([x, 0.0, z])


def _view_basis(right: np.ndarray) -> np.ndarray:
    """Rows: screen-x, screen-y and depth (into the screen) directions in world space (Y up)."""
    y = np.array([0.0, 1.0, 0.0])
    into = np.cross(y, right)
    e = np.radians(ELEVATION_DEG)
    up = np.sin(e) * into + np.cos(e) * y
    fwd = np.cos(e) * into - np.sin(e) * y
    return np.stack([right, up, fwd])


class _Panel:
    """One axes of the canvas with reused artists: ground grid, bones and two labels."""

    def __init__(self, fig: Figure, rect, fig_data: _Figure, scale: float, title: str | None):
        self.f = fig_data
        self.scale = scale
        self.basis = _view_basis(fig_data.right)
        ax = fig.add_axes(rect)
        ax.set_axis_off()
        self.ax = ax
        self.grid = LineCollection([], linewidths=0.8, zorder=1)
        self.bones = LineCollection([], linewidths=max(2.0, 3.0 * PANEL_PX / 320), capstyle="round", zorder=2)
        ax.add_collection(self.grid)
        ax.add_collection(self.bones)
        self.label = ax.text(0.03, 0.03, "", transform=ax.transAxes, fontsize=8, color="0.35", zorder=3)
        if title:
            ax.text(0.5, 0.97, title, transform=ax.transAxes, ha="center", va="top", fontsize=10, zorder=3)
        # Ground grid: spacing a "nice" number near a third of the body height, faded out with distance from the
        # camera target so that re-centring the patch on the grid is invisible.
        raw = scale / 3
        p10 = 10 ** np.floor(np.log10(raw))
        self.spacing = p10 * min((1, 2, 5, 10), key=lambda m: abs(np.log(m * p10 / raw)))
        self.grid_n = int(np.ceil(2.2 * scale / self.spacing))
        self._build_grid()

    def draw(self, t: int, key: bool, label: str) -> None:
        t = min(t, self.f.num_frames - 1)            # shorter motions hold their last frame
        c = self.f.camera[t]
        seg = self.f.segments[t] - np.array([c[0], self.f.ground, c[2]])
        v = seg @ self.basis.T                        # (S, 2, 3) screen x, y, depth
        depth = v[:, :, 2].mean(axis=1)
        order = np.argsort(-depth)                    # far bones first, near bones on top
        span = max(np.ptp(depth), 1e-9)
        far = ((depth[order] - depth.min()) / span)[:, None]
        rgb = KEY_RGB if key else BODY_RGB
        # Far-side limbs lighter: a depth cue that needs no joint names.
        colours = rgb * (1 - 0.45 * far) + 0.45 * far
        self.bones.set_segments(v[order, :, :2])
        self.bones.set_color(np.concatenate([colours, np.ones((len(order), 1))], axis=1))
        self._draw_grid(c)
        h = self.scale
        # Hips at about half the height put the feet a quarter up the panel and leave room above the head.
        cy = self.f.lift[t] * self.basis[1, 1]
        self.ax.set_xlim(-0.72 * h, 0.72 * h)
        self.ax.set_ylim(cy - 0.82 * h, cy + 0.62 * h)
        self.label.set_text(label)

    def _draw_grid(self, c: np.ndarray) -> None:
        s = self.spacing
        # The patch is fixed around the grid cell under the camera; moving it is a screen translation (the view
        # direction never changes), so its paths are built once and only the offset and the fades change.
        o = np.floor(c[[0, 2]] / s) * s - c[[0, 2]]
        screen = self.basis[:2][:, [0, 2]] @ o
        self.grid_shift.clear().translate(screen[0], screen[1])
        d = np.hypot(self.grid_mid[:, 0] + o[0], self.grid_mid[:, 1] + o[1])
        self.grid_rgba[:, 3] = np.clip(1 - d / (self.grid_n * s), 0, 1) ** 1.5 * 0.6
        self.grid.set_color(self.grid_rgba)

    def _build_grid(self) -> None:
        s, n = self.spacing, self.grid_n
        ks = np.arange(-n, n + 1) * s
        # Every cell edge is its own segment, so that each can fade on its own.
        a = np.stack(np.meshgrid(ks, ks[:-1], indexing="ij"), -1).reshape(-1, 2)     # edges along z
        b = np.stack(np.meshgrid(ks[:-1], ks, indexing="ij"), -1).reshape(-1, 2)     # edges along x
        p0 = np.concatenate([a, b])
        p1 = np.concatenate([a + [0, s], b + [s, 0]])
        mid = (p0 + p1) / 2
        keep = np.hypot(mid[:, 0], mid[:, 1]) < (n + 1.5) * s                    # the rest is always faded out
        pts = np.stack([p0[keep], p1[keep]], axis=1)                                # (E, 2, 2) x, z
        self.grid_mid = mid[keep]
        self.grid.set_segments(pts @ self.basis[:2][:, [0, 2]].T)
        self.grid_rgba = np.tile([0.55, 0.55, 0.55, 0.0], (len(pts), 1))
        self.grid_shift = Affine2D()
        self.grid.set_transform(self.grid_shift + self.ax.transData)


def _canvas(cols: int, rows: int, px: int):
    px += px % 2                                       # libx264 with yuv420p needs even sizes
    fig = Figure(figsize=(cols * px / DPI, rows * px / DPI), dpi=DPI, facecolor="white")
    return fig, FigureCanvasAgg(fig)


def _grab(canvas: FigureCanvasAgg) -> np.ndarray:
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _write_frames(out_path, ext: str, frames: list[np.ndarray], fps: float) -> None:
    try:
        _write_frames_to(out_path, ext, frames, fps)
    except OSError as err:
        raise write_error(out_path, err) from None


def _write_frames_to(out_path, ext: str, frames: list[np.ndarray], fps: float) -> None:
    import imageio.v3 as iio

    with atomic_path(out_path, suffix=ext) as tmp:  # the writers go by the suffix
        tmp = str(tmp)
        if ext == ".gif":
            _write_gif(tmp, frames, fps)
        elif ext == ".mp4":
            # "veryfast" halves the encode time of the default preset; line drawings compress well either way.
            iio.imwrite(tmp, np.stack(frames), extension=".mp4", plugin="FFMPEG", fps=fps, codec="libx264",
                        pixelformat="yuv420p", macro_block_size=2, ffmpeg_log_level="quiet",
                        output_params=["-preset", "veryfast"])
            _check_mp4(tmp)  # ffmpeg reports a failed write (a full disk) only on its own stderr
        else:
            from PIL import Image

            with open(tmp, "wb") as f:  # (our own file: a failed close is our error, not a warning at exit)
                Image.fromarray(frames[0]).save(f, format="PNG")


def _check_mp4(path) -> None:
    """The file is a complete MP4: its top-level boxes span it exactly and include the movie header ('moov', which
    ffmpeg writes last). Raises OSError (ENOSPC when the disk is full) otherwise."""
    import errno
    import os

    size = os.path.getsize(path)
    seen, pos = set(), 0
    with open(path, "rb") as f:
        while pos < size:
            f.seek(pos)
            head = f.read(16)
            if len(head) < 8:
                break
            n, kind = int.from_bytes(head[:4], "big"), head[4:8]
            if n == 1 and len(head) == 16:
                n = int.from_bytes(head[8:16], "big")
            elif n == 0:
                n = size - pos
            if n < 8:
                break
            seen.add(kind)
            pos += n
    if pos != size or b"moov" not in seen or b"mdat" not in seen:
        st = os.statvfs(os.path.dirname(os.path.abspath(path)))
        if st.f_bavail * st.f_frsize < (1 << 20):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        raise OSError(errno.EIO, "the MP4 encoder did not finish the file", str(path))


def _write_gif(path, frames: list[np.ndarray], fps: float) -> None:
    """GIF through Pillow (imageio's own GIF backend) with a fast per-frame octree palette: Pillow's default
    median-cut quantisation took more than half of the render time.

    GIF stores delays in centiseconds; rounding the cumulative times keeps the average rate exact (15 fps ->
    70, 60, 70 ms ...). Pillow merges identical consecutive frames; every frame carries its frame number, so
    none are identical."""
    from PIL import Image

    ims = [Image.fromarray(f).quantize(256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
           for f in frames]
    ends = np.round(np.arange(1, len(ims) + 1) * 100.0 / fps)
    delays = (np.diff(ends, prepend=0) * 10).astype(int).tolist()
    ims[0].save(path, format="GIF", save_all=True, append_images=ims[1:], duration=delays, loop=0,
                optimize=False)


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
