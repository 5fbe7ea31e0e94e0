"""Issue 17, cases 1-5 and 9-11: a hostile user's inputs end in one clean line naming the file, frame or argument,
nothing is written, nothing is lost, and nothing runs away in memory or time. (Checkpoints, crash windows and
the run-folder lock, cases 6-8, are in test_robustness_checkpoint.py; the 500-run matrix and the 10,000-file
fuzz are benchmarks/robustness.py.)"""

from __future__ import annotations

import errno
import json
import os
import resource
import shutil
import signal
import time
import tracemalloc
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from conftest import file_mode, run_cli
from kinetween.data.bvh import load_bvh, read_bvh_text, save_bvh
from kinetween.errors import BVHError

FIXTURES = Path(__file__).parent / "fixtures"
REAL = FIXTURES / "real"
WALK = REAL / "dataset-1_walk_happy_002.bvh"
SYNTH = FIXTURES / "synthetic_root_positions.bvh"
FAST = ["--num-inference-steps", "2"]




def assert_clean(rc, err, *needles):
    assert rc in (1, 2), (rc, err)
    lines = [ln for ln in err.strip().replace("\r", "\n").splitlines() if ln and "%|" not in ln]  # (progress bars)
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("kinetween"), err
    for n in needles:
        assert n in lines[0], (n, lines[0])


def listing(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.fixture
def work(tmp_path):
    clip = tmp_path / "in.bvh"
    shutil.copy(WALK, clip)
    return tmp_path, clip


# --- 1. inputs destroyed -----------------------------------------------------------------------------------

@pytest.mark.parametrize("form", ["convert", "inbetween", "inbetween-samples", "via-link", "stitch", "render"])
def test_an_output_that_is_an_input_is_refused_and_the_input_kept(work, capsys, form):
    tmp, clip = work
    before = listing(tmp)
    if form == "convert":
        argv = ["convert", clip, clip]
    elif form == "inbetween":
        argv = ["inbetween", "--clip", clip, "--keyframes", "0,20", "--out", clip, *FAST]
    elif form == "inbetween-samples":  # OUT_1.bvh is the clip
        shutil.copy(clip, tmp / "o_1.bvh")
        before = listing(tmp)
        argv = ["inbetween", "--clip", tmp / "o_1.bvh", "--keyframes", "0,20", "--out", tmp / "o.bvh", "--samples", "2"]
    elif form == "via-link":
        (tmp / "sub").mkdir()
        os.symlink(clip, tmp / "sub" / "link.bvh")
        before = listing(tmp)
        argv = ["convert", clip, tmp / "sub" / ".." / "sub" / "link.bvh"]
    elif form == "stitch":
        argv = ["stitch", clip, WALK, "--transition", "10", "--out", clip, *FAST]
    else:
        shutil.copy(clip, tmp / "in.png")
        before = listing(tmp)
        argv = ["render", tmp / "in.png", "--out", tmp / "in.png"]
    rc, out, err = run_cli(capsys, *argv)
    assert_clean(rc, err, "refusing to overwrite")
    assert listing(tmp) == before and out == ""


def test_a_job_list_whose_output_is_another_jobs_input_is_refused(work, capsys):
    tmp, clip = work
    other = tmp / "other.bvh"
    shutil.copy(WALK, other)
    jobs = [{"clip": str(clip), "keyframes": "0,20", "out": str(tmp / "a.bvh")},
            {"clip": str(WALK), "keyframes": "0,20", "out": str(other)},
            {"poses": str(other), "at": [0], "out": str(tmp / "b.bvh")}]
    (tmp / "jobs.json").write_text(json.dumps(jobs))
    before = listing(tmp)
    rc, _, err = run_cli(capsys, "inbetween", "--jobs", tmp / "jobs.json")
    assert_clean(rc, err, "other.bvh", "refusing to overwrite")
    assert listing(tmp) == before


# --- 2. the format follows the extension -------------------------------------------------------------------

@pytest.mark.parametrize("name", ["x.gif", "x.txt", "x", "x.BVH.bak"])
def test_an_output_extension_kinetween_does_not_write_is_refused(work, capsys, name):
    tmp, clip = work
    for argv in (["convert", clip, tmp / name],
                 ["inbetween", "--clip", clip, "--keyframes", "0,20", "--out", tmp / name, *FAST],
                 ["stitch", clip, WALK, "--transition", "10", "--out", tmp / name, *FAST]):
        rc, _, err = run_cli(capsys, *argv)
        assert_clean(rc, err, str(tmp / name), ".bvh, .glb, .gltf")
    assert sorted(p.name for p in tmp.iterdir()) == ["in.bvh"]


def test_gltf_and_glb_outputs_are_gltf(work, capsys):
    tmp, clip = work
    assert run_cli(capsys, "convert", clip, tmp / "a.gltf")[0] == 0
    assert json.loads((tmp / "a.gltf").read_text())["asset"]["version"] == "2.0"
    assert run_cli(capsys, "convert", clip, tmp / "a.GLB")[0] == 0
    assert (tmp / "a.GLB").read_bytes()[:4] == b"glTF"
    assert run_cli(capsys, "inbetween", "--clip", clip, "--keyframes", "0,10", "--out", tmp / "i.gltf", *FAST)[0] == 0
    assert json.loads((tmp / "i.gltf").read_text())["asset"]["generator"] == "kinetween"


# --- 3. memory and time bombs ------------------------------------------------------------------------------

@contextmanager
def bounded(seconds: float, megabytes: float | None = None):
    """The block must finish within ``seconds`` and allocate at most ``megabytes`` at its peak (tracemalloc,
    which numpy reports to; it slows Python code down several times, so time-only checks leave it off)."""
    if megabytes is not None:
        tracemalloc.start()
    t0 = time.perf_counter()
    try:
        yield
    finally:
        peak = tracemalloc.get_traced_memory()[1] / 1e6 if megabytes is not None else 0.0
        if megabytes is not None:
            tracemalloc.stop()
    elapsed = time.perf_counter() - t0
    assert elapsed < seconds, f"took {elapsed:.1f} s"
    assert megabytes is None or peak < megabytes, f"peak {peak:.0f} MB"


def _with_frame_time(text: str, frame_time: str) -> str:
    head, sep, rest = text.partition("Frame Time:")
    return head + sep + " " + frame_time + "\n" + rest.split("\n", 1)[1]


def test_a_slow_clip_or_a_huge_rate_is_refused_before_resampling(work, capsys):
    tmp, clip = work
    slow = tmp / "slow.bvh"
    slow.write_text(_with_frame_time(WALK.read_text(), "1000"))
    with bounded(20, 150):
        rc, _, err = run_cli(capsys, "inbetween", "--clip", slow, "--keyframes", "0,20", "--out", tmp / "o.bvh", *FAST)
    assert_clean(rc, err, str(slow), "more than kinetween makes")
    with bounded(5, 50):
        for argv in (["convert", clip, tmp / "o.bvh", "--fps", "1e6"], ["render", clip, "--out", tmp / "o.gif", "--fps",
                                                                         "1e6"]):
            rc, _, err = run_cli(capsys, *argv)
            assert_clean(rc, err, "--fps")
        rc, _, err = run_cli(capsys, "convert", slow, tmp / "o.bvh", "--fps", "9000")
        assert_clean(rc, err, "more than kinetween makes")
    assert sorted(p.name for p in tmp.iterdir()) == ["in.bvh", "slow.bvh"]


@pytest.mark.parametrize("spec", ["0-99999999", "0,99999999", "5-3", "0-9999,0-9999"])
def test_a_huge_frame_list_is_refused_before_it_is_made(work, capsys, spec):
    tmp, clip = work
    with bounded(5, 20):
        rc, _, err = run_cli(capsys, "inbetween", "--clip", clip, "--keyframes", spec, "--out", tmp / "o.bvh")
    assert_clean(rc, err, "--keyframes")
    assert not (tmp / "o.bvh").exists()


def test_reading_stops_at_the_declared_frames(tmp_path, capsys):
    """A clip followed by 2 GB of zeros (a sparse file: no disk used) is read in bounded time and memory."""
    big = tmp_path / "zeros.bvh"
    shutil.copy(WALK, big)
    with open(big, "r+b") as f:
        f.truncate(2 << 30)
    with bounded(10, 200):
        with pytest.raises(BVHError, match="more frame lines than the"):
            load_bvh(big)
        rc, _, err = run_cli(capsys, "info", big)
    assert_clean(rc, err, str(big))
    assert (tmp_path / "zeros.bvh").stat().st_size == 2 << 30


def test_info_on_a_huge_file_of_zeros_reads_only_its_start(tmp_path, capsys):
    sparse = tmp_path / "sparse.bvh"
    with open(sparse, "wb") as f:
        f.truncate(2 << 30)
    with bounded(10, 120):
        rc, _, err = run_cli(capsys, "info", sparse)
    assert_clean(rc, err, "missing HIERARCHY")
    assert len(err.replace(str(sparse), "FILE")) < 240  # a short excerpt of the zeros, whatever the path's length


def _chain(depth: int, nested: bool = True) -> str:
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 3 Xposition Yposition Zposition"]
    for j in range(1, depth):
        lines += [f"JOINT j{j}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"] + ([] if nested else ["}"])
    lines += ["}"] * (depth if nested else 1) + ["MOTION", "Frames: 1", "Frame Time: 0.1", " ".join(["0"] * (depth + 2))]
    return "\n".join(lines) + "\n"


def test_deep_nesting_and_too_many_joints_are_refused_quickly(tmp_path, capsys):
    deep = tmp_path / "deep.bvh"
    deep.write_text(_chain(100_000))
    with bounded(10):
        for cmd in (["info", deep], ["convert", deep, tmp_path / "o.bvh"]):
            rc, out, err = run_cli(capsys, *cmd)
            assert_clean(rc, err, "nested more than")
            assert out == ""
    wide = tmp_path / "wide.bvh"
    wide.write_text(_chain(20_000, nested=False))
    with bounded(10):
        rc, _, err = run_cli(capsys, "info", wide)
    assert_clean(rc, err, "more than 10000 joints")
    assert not (tmp_path / "o.bvh").exists()


def test_parsing_is_linear_in_the_joints():
    """10,000 joints (the cap) parse in well under the 3.7 s that 20,000 took when the name check was a list scan;
    compared with 2,500 joints the time grows about 4x, not 16x."""
    small, large = _chain(2_500, nested=False), _chain(10_000, nested=False)
    read_bvh_text(small)

    def timed(text):
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            m = read_bvh_text(text)
            best = min(best, time.perf_counter() - t0)
        return best, m

    t_small, _ = timed(small)
    t_large, m = timed(large)
    assert m.skeleton.num_joints == 10_000
    assert t_large < 3.0 and t_large < 9 * t_small, (t_small, t_large)


@pytest.mark.parametrize("mutation,needle", [
    (lambda t, n: t.replace("JOINT Hips", f"JOINT {n}", 1).replace("JOINT Spine", f"JOINT {n}", 1),
     "duplicate joint name 'JJJ"),
    (lambda t, n: t.replace("JOINT Hips\n  {\n    OFFSET 0", f"JOINT {n}\n  {{\n    OFFSET x", 1), "OFFSET of 'JJJ"),
])
def test_error_messages_quote_only_a_prefix_of_a_huge_name(tmp_path, capsys, mutation, needle):
    name = "J" * 6_000_000
    text = mutation(WALK.read_text(), name)
    assert name in text
    (tmp_path / "long.bvh").write_text(text)
    rc, _, err = run_cli(capsys, "info", tmp_path / "long.bvh")
    assert_clean(rc, err, needle)
    assert len(err) < 300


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


# --- 5. job files ------------------------------------------------------------------------------------------

WRONG_TYPES = [{"keyframes": 5}, {"keyframes": [1.5, 3]}, {"keyframes": [True, 3]}, {"keyframes": {"a": 1}},
               {"keyframes": []}, {"keyframes": [0, 10**30]}, {"keyframes": "0-99999999"}, {"start_frame": 1.7},
               {"start_frame": "3"}, {"start_frame": -2}, {"length": 0.5}, {"length": 10**12}, {"seed": 2**70},
               {"seed": "x"}, {"out": 3}, {"out": ["a.bvh"]}, {"clip": None, "poses": None}, {"clip": 7},
               {"out": "x.gif"}, {"keyframes": "0,5,5"}, {"extra": 1}]


@pytest.mark.parametrize("change", WRONG_TYPES, ids=lambda c: json.dumps(c)[:40])
def test_a_wrong_value_in_a_job_is_one_line_naming_the_job(work, capsys, change):
    tmp, clip = work
    good = {"clip": str(clip), "keyframes": "0,20", "out": str(tmp / "a.bvh")}
    bad = dict(good, out=str(tmp / "b.bvh"))
    bad.update(change)
    bad = {k: v for k, v in bad.items() if v is not None}
    (tmp / "jobs.json").write_text(json.dumps([good, bad]))
    rc, out, err = run_cli(capsys, "inbetween", "--jobs", tmp / "jobs.json")
    assert_clean(rc, err, "job 2")
    assert out == "" and sorted(p.name for p in tmp.iterdir()) == ["in.bvh", "jobs.json"]


@pytest.mark.parametrize("content", [os.urandom(4000), b"[" * 100_000 + b"]" * 100_000, b"{}", b"[]", b"",
                                     b"\xff\xfe[{}]", ("[" + "{}," * 2000 + "{}]").encode()],
                         ids=["binary", "nested-100k", "object", "empty-list", "empty", "utf16", "2001-jobs"])
def test_a_job_file_that_is_not_a_job_list_is_one_line(work, capsys, content):
    tmp, _ = work
    (tmp / "jobs.json").write_bytes(content)
    with bounded(10, 100):
        rc, _, err = run_cli(capsys, "inbetween", "--jobs", tmp / "jobs.json")
    assert_clean(rc, err, str(tmp / "jobs.json"))
    assert len(err) < 400


def test_every_job_is_checked_before_any_runs(work, capsys):
    """Job 2 asks for a key frame past the end of its clip: job 1 is not written, job 3 is not run."""
    tmp, clip = work
    jobs = [{"clip": str(clip), "keyframes": "0,20", "out": str(tmp / "a.bvh")},
            {"clip": str(clip), "keyframes": "0,5000", "length": 5001, "out": str(tmp / "b.bvh")},
            {"clip": str(clip), "keyframes": "0,30", "out": str(tmp / "c.bvh")}]
    (tmp / "jobs.json").write_text(json.dumps(jobs))
    rc, out, err = run_cli(capsys, "inbetween", "--jobs", tmp / "jobs.json", *FAST)
    assert_clean(rc, err, "job 2", "past the end of the clip")
    assert out == "" and sorted(p.name for p in tmp.iterdir()) == ["in.bvh", "jobs.json"]
    jobs[1] = {"clip": str(clip), "keyframes": [0, 25], "out": str(tmp / "b.bvh")}
    (tmp / "jobs.json").write_text(json.dumps(jobs))
    assert run_cli(capsys, "inbetween", "--jobs", tmp / "jobs.json", *FAST)[0] == 0
    assert all((tmp / n).exists() for n in ("a.bvh", "b.bvh", "c.bvh"))


@pytest.mark.parametrize("jobs,needle", [
    ([{"clip": "{clip}", "keyframes": "0,20", "out": "{tmp}/a.bvh"},
      {"clip": "{clip}", "keyframes": "0,30", "out": "{tmp}/./a.bvh"}], "written twice"),
    ([{"clip": "{clip}", "poses": "{clip}", "keyframes": "0,20", "at": [0], "out": "{tmp}/a.bvh"}], "exactly one"),
    ([{"clip": "{clip}", "keyframes": "0,20", "start_frame": 1.7, "out": "{tmp}/a.bvh"}], "start_frame"),
    ([{"poses": "{clip}", "at": [0, 1], "start_frame": 3, "out": "{tmp}/a.bvh"}], "start_frame"),
])
def test_duplicate_outputs_two_sources_and_fractional_frames_are_refused(work, capsys, jobs, needle):
    tmp, clip = work
    text = json.dumps(jobs).replace("{clip}", str(clip)).replace("{tmp}", str(tmp))
    (tmp / "jobs.json").write_text(text)
    rc, _, err = run_cli(capsys, "inbetween", "--jobs", tmp / "jobs.json")
    assert_clean(rc, err, needle)
    assert sorted(p.name for p in tmp.iterdir()) == ["in.bvh", "jobs.json"]


# --- 9. a full disk ----------------------------------------------------------------------------------------

@contextmanager
def file_size_limit(nbytes: int):
    """Writes past ``nbytes`` in any file fail with EFBIG, as a full disk fails them with ENOSPC (the CLI reports
    both as 'no space left')."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old)


@pytest.mark.parametrize("argv", [
    ["render", "{clip}", "--out", "{tmp}/o.gif"],
    ["render", "{clip}", "--out", "{tmp}/o.png"],
    ["render", "{clip}", "--out", "{tmp}/o.mp4"],
    ["convert", "{clip}", "{tmp}/o.bvh"],
    ["convert", "{clip}", "{tmp}/o.glb"],
    ["inbetween", "--clip", "{clip}", "--keyframes", "0,30", "--out", "{tmp}/o.bvh", "--gif", *FAST],
    ["inbetween", "--clip", "{clip}", "--keyframes", "0,30", "--out", "{tmp}/o.bvh", "--samples", "3", "--gif", *FAST],
], ids=["render-gif", "render-png", "render-mp4", "convert-bvh", "convert-glb", "inbetween-gif",
        "inbetween-samples-gif"])
def test_a_full_disk_is_one_line_and_leaves_nothing(work, capsys, argv):
    tmp, clip = work
    argv = [a.format(clip=clip, tmp=tmp) for a in argv]
    with file_size_limit(24_000):  # the BVH of 31 frames fits, a GIF or a whole clip does not
        rc, out, err = run_cli(capsys, *argv)
    # (ffmpeg, a process of its own, only fails to finish the MP4: there the message says so)
    assert_clean(rc, err, "cannot write file" if argv[-1].endswith(".mp4") else "no space left")
    assert out == "" and sorted(p.name for p in tmp.iterdir()) == ["in.bvh"]


def test_multi_file_outputs_are_all_or_nothing(work, capsys, monkeypatch):
    """The third of three samples fails to write (ENOSPC): OUT_0 and OUT_1 are not left behind."""
    import kinetween.api as api

    tmp, clip = work
    real, calls = api.save_motion, []

    def flaky(motion, path):
        calls.append(path)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(motion, path)

    monkeypatch.setattr(api, "save_motion", flaky)
    rc, out, err = run_cli(capsys, "inbetween", "--clip", clip, "--keyframes", "0,30", "--out", tmp / "o.bvh",
                       "--samples", "3", *FAST)
    assert_clean(rc, err, "no space left", str(tmp / "o_2.bvh"))
    assert len(calls) == 3 and sorted(p.name for p in tmp.iterdir()) == ["in.bvh"]


def test_prepare_on_a_full_disk_is_one_line_and_leaves_nothing(tmp_path, capsys):
    src = tmp_path / "clips"
    src.mkdir()
    for p in sorted(REAL.glob("*.bvh"))[:3]:
        shutil.copy(p, src / p.name)
    with file_size_limit(200_000):
        rc, _, err = run_cli(capsys, "prepare", src, "--out", tmp_path / "ds", "--workers", "1")
    assert_clean(rc, err, "no space left", str(tmp_path / "ds"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clips"]


# --- 10. file modes ----------------------------------------------------------------------------------------



def test_outputs_follow_the_umask_and_an_overwritten_one_keeps_its_mode(work, capsys, umask022):
    tmp, clip = work
    for name in ("o.bvh", "o.glb", "o.gltf"):
        (tmp / name).write_text("old")
        os.chmod(tmp / name, 0o600 if name != "o.glb" else 0o644)
        assert run_cli(capsys, "convert", clip, tmp / name)[0] == 0
        assert file_mode(tmp / name) == (0o600 if name != "o.glb" else 0o644), name
    (tmp / "s_1.gif").write_text("old")
    os.chmod(tmp / "s_1.gif", 0o600)
    assert run_cli(capsys, "inbetween", "--clip", clip, "--keyframes", "0,20", "--out", tmp / "s.bvh", "--samples", "2",
               "--gif", *FAST)[0] == 0
    for name in ("s_0.bvh", "s_1.bvh", "s_0.gif"):
        assert file_mode(tmp / name) == 0o644, name
    assert file_mode(tmp / "s_1.gif") == 0o600
    os.umask(0o077)
    assert run_cli(capsys, "convert", clip, tmp / "new.bvh")[0] == 0
    assert file_mode(tmp / "new.bvh") == 0o600


def test_prepared_dataset_files_follow_the_umask(tmp_path, umask022):
    from kinetween.data.prepare import prepare

    prepare([sorted(REAL.glob("*.bvh"))[0], sorted(REAL.glob("*.bvh"))[1]], tmp_path / "ds", workers=1, progress=False,
            window=20)
    assert file_mode(tmp_path / "ds") == 0o755
    assert file_mode(tmp_path / "ds" / "arrays.npz") == 0o644 and file_mode(tmp_path / "ds" / "meta.json") == 0o644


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


# --- the helpers -------------------------------------------------------------------------------------------

def test_a_fifo_or_a_folder_is_not_read_as_a_clip(tmp_path, capsys):
    os.mkfifo(tmp_path / "fifo.bvh")
    (tmp_path / "dir.bvh").mkdir()
    with bounded(5, 20):
        for p in ("fifo.bvh", "dir.bvh"):
            rc, _, err = run_cli(capsys, "info", tmp_path / p)
            assert_clean(rc, err, p)


def test_arguments_errors_are_one_line(capsys):
    for argv in (["inbetween", "--nonsense"], ["frobnicate"], ["render", "x.bvh"], ["convert", "a", "b", "--fps",
                                                                                     "x" * 100_000]):
        rc, out, err = run_cli(capsys, *argv)
        assert rc in (1, 2) and len(err.strip().splitlines()) == 1 and len(err) < 600, err
