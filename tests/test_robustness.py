"""Issue 17, cases 1-2 and the CLI's own checks: an output that is one of the inputs (directly, through a link, as
a sample's numbered file or another job's input) is refused and the input kept; an output extension kinetween
does not write is refused, .gltf and .glb are glTF; a FIFO or a folder is not read as a clip; argument errors are
one line. The other cases of issue 17: memory and time bombs (3) in test_robustness_bombs.py, bad values (4) and
non-finite input (11) in test_robustness_values.py, job files (5) in test_robustness_jobs.py, a full disk (9) and
file modes (10) in test_robustness_disk.py; checkpoints, crash windows and the run-folder lock (6-8) in
test_robustness_checkpoint.py; the 500-run matrix and the 10,000-file fuzz are benchmarks/robustness.py."""

from __future__ import annotations

import json
import os
import shutil

import pytest

from conftest import run_cli
from robustness_helpers import FAST, WALK, assert_clean, bounded, listing
from robustness_helpers import work_fixture  # noqa: F401 (the fixture `work`)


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
