"""Stick-figure previews: frame counts, sizes, key poses in red, atomic writes and errors before writing."""

from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from kinetween.cli import main
from kinetween.data.bvh import load_bvh
from kinetween.data.motion import Motion
from kinetween.data.skeleton import Skeleton
from kinetween.errors import KeyframeError, KinetweenError
from kinetween.render import PANEL_PX, render_comparison, render_motion, strip_frames

REAL = Path(__file__).parent / "fixtures" / "real"
WALK = REAL / "dataset-1_walk_happy_002.bvh"
RUN = REAL / "dataset-2_run_active_001.bvh"


@pytest.fixture(scope="module")
def clip() -> Motion:
    """A real clip at 15 fps, 20 frames: long enough to move, short enough to render quickly."""
    return load_bvh(WALK).resample(15).slice(10, 30)


def _gif_frames(path) -> np.ndarray:
    frames = iio.imread(path, index=None)
    return frames[..., :3]


def _red_pixels(img: np.ndarray) -> int:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return int(np.count_nonzero((r > 150) & (r - g > 80) & (r - b > 80)))


def test_gif_has_one_image_per_frame_at_motion_fps(clip, tmp_path):
    out = tmp_path / "clip.gif"
    render_motion(clip, out)
    frames = _gif_frames(out)
    assert frames.shape == (clip.num_frames, PANEL_PX, PANEL_PX, 3)
    # GIF delays are whole centiseconds; 15 fps alternates 70 and 60 ms around 66.7.
    assert iio.immeta(out, index=0)["duration"] in (60, 70)
    assert list(tmp_path.iterdir()) == [out]          # the temp file was moved, not left behind


def test_gif_playback_fps_override(clip, tmp_path):
    out = tmp_path / "slow.gif"
    render_motion(clip.slice(0, 3), out, fps=5)
    assert iio.immeta(out, index=0)["duration"] == 200


def test_mp4_readable_with_right_frame_count(clip, tmp_path):
    out = tmp_path / "clip.mp4"
    render_motion(clip, out, highlight=[0], title="walk")
    frames = list(iio.imiter(out, plugin="FFMPEG"))
    assert len(frames) == clip.num_frames
    h, w = frames[0].shape[:2]
    assert (h, w) == (PANEL_PX, PANEL_PX) and h % 2 == 0 and w % 2 == 0
    meta = iio.immeta(out, plugin="FFMPEG")
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert meta["fps"] == pytest.approx(clip.fps)


@pytest.mark.parametrize("panels", [4, 8])
def test_png_strip_width_is_panels_times_panel_width(clip, tmp_path, panels):
    out = tmp_path / "strip.png"
    render_motion(clip, out, highlight=[3, 7], num_panels=panels, title="strip")
    img = iio.imread(out)
    assert img.shape[0] == PANEL_PX
    assert img.shape[1] == panels * PANEL_PX
    assert _red_pixels(img) > 0                       # the highlighted frames made it into the strip


def test_png_strip_with_more_panels_than_frames(clip, tmp_path):
    out = tmp_path / "short.png"
    render_motion(clip.slice(0, 3), out, num_panels=8)
    assert iio.imread(out).shape[1] == 3 * PANEL_PX


def test_highlighted_frames_are_red_and_others_not(clip, tmp_path):
    out = tmp_path / "keys.gif"
    render_motion(clip, out, highlight=[0, 5, clip.num_frames - 1])
    frames = _gif_frames(out)
    for t in (0, 5, clip.num_frames - 1):
        assert _red_pixels(frames[t]) > 50, f"frame {t} should show a red pose"
    for t in (1, 4, 6, 10):
        assert _red_pixels(frames[t]) == 0, f"frame {t} is not a key pose"
    # Something (the neutral figure) is drawn on non-key frames too: dark pixels exist.
    assert np.count_nonzero(frames[10].max(axis=-1) < 120) > 50


def test_strip_frames_keep_highlights_and_spread_the_rest():
    picks = strip_frames(100, 8, [40, 41])
    assert len(picks) == 8 and {40, 41} <= set(picks) and picks == sorted(set(picks))
    assert 0 in picks and 99 in picks
    assert strip_frames(100, 5) == [0, 25, 50, 74, 99]
    # Too many highlights to fit: evenly spaced frames instead.
    assert len(strip_frames(100, 3, range(10))) == 3
    assert strip_frames(2, 8) == [0, 1]


@pytest.mark.parametrize("name", ["clip.jpg", "clip", "clip.GIFX"])
def test_bad_extension_raises_before_writing(clip, tmp_path, name):
    out = tmp_path / "sub" / name
    with pytest.raises(KinetweenError) as err:
        render_motion(clip, out)
    msg = str(err.value)
    assert str(out) in msg and ".gif" in msg and ".mp4" in msg and ".png" in msg
    assert not (tmp_path / "sub").exists()
    with pytest.raises(KinetweenError):
        render_comparison([clip], ["a"], tmp_path / "x.webm")
    assert list(tmp_path.iterdir()) == []


def test_highlight_out_of_range_raises_before_writing(clip, tmp_path):
    with pytest.raises(KeyframeError, match=str(clip.num_frames)):
        render_motion(clip, tmp_path / "a.gif", highlight=[clip.num_frames])
    with pytest.raises(KeyframeError):
        render_motion(clip, tmp_path / "a.png", highlight=[-1])
    assert list(tmp_path.iterdir()) == []


def test_existing_file_is_replaced(clip, tmp_path):
    out = tmp_path / "a.png"
    out.write_bytes(b"old")
    render_motion(clip.slice(0, 2), out, num_panels=2)
    assert iio.imread(out).shape[1] == 2 * PANEL_PX


def test_comparison_frame_count_and_layout(clip, tmp_path):
    out = tmp_path / "cmp.gif"
    short = clip.slice(0, 12)
    render_comparison([clip, short], ["interpolation", "model"], out, highlight=[0])
    frames = _gif_frames(out)
    assert frames.shape == (clip.num_frames, PANEL_PX, 2 * PANEL_PX, 3)
    left, right = frames[:, :, :PANEL_PX], frames[:, :, PANEL_PX:]
    assert _red_pixels(left[0]) > 0 and _red_pixels(right[0]) > 0
    # The shorter motion holds its last pose while the other keeps moving.
    still = np.abs(right[-1].astype(int) - right[-2].astype(int))[40:280, 40:280].max()
    moving = np.abs(left[-1].astype(int) - left[-2].astype(int))[40:280, 40:280].max()
    assert still < 30 < moving


def test_comparison_mp4_and_png(clip, tmp_path):
    mp4 = tmp_path / "cmp.mp4"
    render_comparison([clip, clip, clip], ["a", "b", "c"], mp4)
    assert sum(1 for _ in iio.imiter(mp4, plugin="FFMPEG")) == clip.num_frames
    png = tmp_path / "cmp.png"
    render_comparison([clip, clip.slice(0, 5)], ["a", "b"], png, num_panels=3)
    assert iio.imread(png).shape[:2] == (2 * PANEL_PX, 3 * PANEL_PX)


def test_comparison_rejects_bad_arguments(clip, tmp_path):
    with pytest.raises(KinetweenError, match="labels"):
        render_comparison([clip, clip], ["only one"], tmp_path / "a.gif")
    with pytest.raises(KinetweenError, match="frame rate"):
        render_comparison([clip, load_bvh(RUN).slice(0, 5)], ["a", "b"], tmp_path / "a.gif")
    with pytest.raises(KinetweenError):
        render_comparison([], [], tmp_path / "a.gif")
    assert list(tmp_path.iterdir()) == []


def test_any_skeleton_renders(tmp_path):
    """A three-joint chain with no trajectory and no End Sites: nothing assumes the shared 22-joint layout."""
    sk = Skeleton(names=("a", "b", "c"), parents=(-1, 0, 1),
                  offsets=np.array([[0, 1.0, 0], [0, 0.5, 0], [0.3, 0.3, 0]]),
                  channels=(("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
                            ("Zrotation", "Xrotation", "Yrotation"), ("Zrotation", "Xrotation", "Yrotation")))
    T = 4
    rot = np.zeros((T, 3, 4))
    rot[..., 3] = 1
    pos = np.broadcast_to(sk.offsets, (T, 3, 3)).copy()
    m = Motion(sk, 10.0, rot, pos)
    render_motion(m, tmp_path / "tiny.gif", highlight=[1])
    frames = _gif_frames(tmp_path / "tiny.gif")
    assert len(frames) == T and _red_pixels(frames[1]) > 0 and _red_pixels(frames[0]) == 0


def test_cli_render(tmp_path, capsys):
    out = tmp_path / "run.gif"
    assert main(["render", str(RUN), "--out", str(out), "--highlight", "0-2", "--fps", "15"]) == 0
    frames = _gif_frames(out)
    assert len(frames) == load_bvh(RUN).resample(15).num_frames
    assert _red_pixels(frames[2]) > 0 and _red_pixels(frames[3]) == 0
    assert str(out) in capsys.readouterr().out


def test_cli_render_bad_extension(tmp_path, capsys):
    out = tmp_path / "run.avi"
    assert main(["render", str(RUN), "--out", str(out)]) == 1
    assert ".gif" in capsys.readouterr().err and not out.exists()
