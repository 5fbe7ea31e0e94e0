"""Issue 17, cases 4 and 11, bad values and non-finite input: every bad flag value of every subcommand (negative,
NaN, infinite or zero rates, counts, seeds, devices, --set values) is one clean line naming the flag and writes
nothing; the device error lists what is available; a frame time of 1e-300 and a one-frame clip in a stitch end
cleanly; a key pose of 1e308 or inf is named by input and frame, from the CLI and the library, without warnings."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli
from kinetween.data.bvh import load_bvh, save_bvh
from robustness_helpers import FAST, WALK, _with_frame_time, assert_clean
from robustness_helpers import work_fixture  # noqa: F401 (the fixture `work`)


# --- 4. bad values -----------------------------------------------------------------------------------------

def _one_frame(tmp: Path) -> Path:
    save_bvh(load_bvh(WALK).slice(0, 1), tmp / "one.bvh")
    return tmp / "one.bvh"


BAD_ARGS = {
    "convert --fps -15": ["convert", "{clip}", "{tmp}/o.bvh", "--fps", "-15"],
    "convert --fps nan": ["convert", "{clip}", "{tmp}/o.bvh", "--fps", "nan"],
    "convert --fps inf": ["convert", "{clip}", "{tmp}/o.bvh", "--fps", "inf"],
    "convert --fps 0": ["convert", "{clip}", "{tmp}/o.bvh", "--fps", "0"],
    "render --fps -15": ["render", "{clip}", "--out", "{tmp}/o.gif", "--fps", "-15"],
    "render --fps nan": ["render", "{clip}", "--out", "{tmp}/o.gif", "--fps", "nan"],
    "render --fps inf": ["render", "{clip}", "--out", "{tmp}/o.gif", "--fps", "inf"],
    "render --panels 0": ["render", "{clip}", "--out", "{tmp}/o.png", "--panels", "0"],
    "render --panels 1e9": ["render", "{clip}", "--out", "{tmp}/o.png", "--panels", "1000000000"],
    "inbetween --fps -15": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh", "--fps", "-15"],
    "inbetween --fps nan": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh", "--fps", "nan"],
    "inbetween --fps inf": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh", "--fps", "inf"],
    "inbetween --fps 0": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh", "--fps", "0"],
    "inbetween --samples -3": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh",
                               "--samples", "-3"],
    "inbetween --samples 0": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh",
                              "--samples", "0"],
    "inbetween --length -5": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh",
                              "--length", "-5"],
    "inbetween --start-frame -1": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh",
                                   "--start-frame", "-1"],
    "inbetween --seed -1": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh",
                            "--seed", "-1"],
    "inbetween --eta nan": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh",
                            "--eta", "nan"],
    "inbetween --num-inference-steps -1": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out",
                                           "{tmp}/o.bvh", "--num-inference-steps", "-1"],
    "inbetween --samples 100 --length 10000": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out",
                                               "{tmp}/o.bvh", "--samples", "100", "--length", "10000"],
    "stitch --context 0": ["stitch", "{clip}", "{clip}", "--transition", "10", "--context", "0", "--out", "{tmp}/s.bvh"],
    "stitch --context -1": ["stitch", "{clip}", "{clip}", "--transition", "10", "--context", "-1", "--out",
                            "{tmp}/s.bvh"],
    "stitch --transition 0": ["stitch", "{clip}", "{clip}", "--transition", "0", "--out", "{tmp}/s.bvh"],
    "inbetween --device cuda": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh",
                                "--device", "cuda:7"],
    "inbetween --device mps": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh",
                               "--device", "mps"],
    "inbetween --device foo": ["inbetween", "--clip", "{clip}", "--keyframes", "0,10", "--out", "{tmp}/o.bvh",
                               "--device", "foo"],
    "train --device foo": ["train", "--data", "{tmp}", "--out", "{tmp}/run", "--device", "foo"],
    "train --batch-size 0": ["train", "--data", "{tmp}", "--out", "{tmp}/run", "--batch-size", "0"],
    "train --lr nan": ["train", "--data", "{tmp}", "--out", "{tmp}/run", "--lr", "nan"],
    "train --steps 0": ["train", "--data", "{tmp}", "--out", "{tmp}/run", "--steps", "0"],
    "train --steps -5": ["train", "--data", "{tmp}", "--out", "{tmp}/run", "--steps", "-5"],
    "train --set train.steps=0": ["train", "--data", "{tmp}", "--out", "{tmp}/run", "--set", "train.steps=0"],
    "train --set train.lr=nan": ["train", "--data", "{tmp}", "--out", "{tmp}/run", "--set", "train.lr=nan"],
    "prepare --fps nan": ["prepare", "{tmp}", "--out", "{tmp}/ds", "--fps", "nan"],
    "prepare --window 1e9": ["prepare", "{tmp}", "--out", "{tmp}/ds", "--window", "1000000000"],
    "prepare --workers 0": ["prepare", "{tmp}", "--out", "{tmp}/ds", "--workers", "0"],
}


@pytest.mark.parametrize("case", sorted(BAD_ARGS))
def test_a_bad_value_is_one_clean_line_naming_it_and_writes_nothing(work, capsys, case):
    tmp, clip = work
    argv = [a.format(clip=clip, tmp=tmp) for a in BAD_ARGS[case]]
    before = sorted(p.name for p in tmp.iterdir())
    rc, out, err = run_cli(capsys, *argv)
    flag = case.split()[1]
    assert_clean(rc, err, case.split()[2].split("=")[0] if flag == "--set" else flag)
    assert "wrote" not in out
    assert sorted(p.name for p in tmp.iterdir()) == before


def test_the_device_error_says_what_is_available(work, capsys):
    tmp, clip = work
    rc, _, err = run_cli(capsys, "inbetween", "--clip", clip, "--keyframes", "0,10", "--out", tmp / "o.bvh", "--device",
                     "foo")
    assert_clean(rc, err, "--device", "'foo' is not available", "available: cpu")


def test_render_of_a_clip_with_a_frame_time_of_1e_300_is_a_bvh_error(work, capsys):
    tmp, clip = work
    fast = tmp / "fast.bvh"
    fast.write_text(_with_frame_time(WALK.read_text(), "1e-300"))
    rc, _, err = run_cli(capsys, "render", fast, "--out", tmp / "o.gif")
    assert_clean(rc, err, f"{fast}:", "Frame Time")
    assert not (tmp / "o.gif").exists()


def test_stitch_with_a_one_frame_clip_gives_motion_or_a_clean_error(work, capsys):
    tmp, clip = work
    one = _one_frame(tmp)
    for clips in ([one, clip], [clip, one], [one, one]):
        out = tmp / "s.bvh"
        rc, _, err = run_cli(capsys, "stitch", *clips, "--transition", "10", "--out", out, *FAST)
        if rc == 0:
            assert load_bvh(out).num_frames == sum(load_bvh(c).num_frames for c in clips) + 10
            out.unlink()
        else:
            assert_clean(rc, err)
            assert not out.exists()


# --- 11. non-finite input ----------------------------------------------------------------------------------

def test_a_key_pose_of_1e308_names_the_input_and_frame_without_warnings(work, capsys):
    tmp, clip = work
    m = load_bvh(WALK)
    pos = m.local_positions.copy()
    pos[4, 1, 0] = 1e308
    bad = tmp / "huge.bvh"
    save_bvh(m.with_frames(m.local_rotations, pos), bad)
    for argv in (["inbetween", "--clip", bad, "--keyframes", "0-3,20", "--out", tmp / "o.bvh", *FAST],
                 ["inbetween", "--poses", bad, "--at", ",".join(str(3 * i) for i in range(m.num_frames)), "--out",
                  tmp / "o.bvh", *FAST],
                 ["stitch", clip, bad, "--transition", "10", "--out", tmp / "o.bvh", *FAST],
                 ["render", bad, "--out", tmp / "o.png"]):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            rc, _, err = run_cli(capsys, *argv)
        assert_clean(rc, err, "frame 4")
        assert ("huge.bvh" in err) or ("clip 2" in err) or ("o.png" in err), err
    assert not (tmp / "o.bvh").exists() and not (tmp / "o.png").exists()


def test_the_library_names_a_non_finite_key_pose_too():
    from kinetween.api import load_model
    from kinetween.errors import KeyframeError
    from kinetween.sampling.inbetween import inbetween

    model = load_model()
    m = load_bvh(WALK).resample(model.fps).slice(0, 3)
    pos = m.local_positions.copy()
    pos[2, 0, 1] = np.inf
    with pytest.raises(KeyframeError, match=r"pose 2 \(output frame 40\)"):
        inbetween(model, m.with_frames(m.local_rotations, pos), [0, 1, 40])
