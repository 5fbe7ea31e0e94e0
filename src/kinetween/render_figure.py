"""The drawing of the stick-figure previews: a motion's bones per frame, the camera and the panels of a canvas.

The figure is a 2D matplotlib canvas with our own orthographic camera (a 3/4 view from slightly above) rather
than mplot3d: projecting with numpy and updating a few ``LineCollection``s per frame is several times faster.
Scale adapts to the skeleton (its height sets the view size and the ground grid spacing); the camera follows a
smoothed copy of the trajectory joint so that the figure stays centred while the grid shows the travel.
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.transforms import Affine2D

from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion

PANEL_PX = 320
DPI = 100
KEY_RGB = np.array([0.84, 0.10, 0.11])      # highlighted (key) poses
BODY_RGB = np.array([0.20, 0.28, 0.40])     # everything else: a dark slate, never red-dominant
ELEVATION_DEG = 20.0                          # camera looks this much downwards
YAW_DEG = 30.0                                # travel direction turned this much away from the image plane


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
