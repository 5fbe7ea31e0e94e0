"""Issue 17, case 5, job files (`kinetween inbetween --jobs`): a wrong value in a job is one line naming the job; a
file that is not a job list (binary, deeply nested, empty, UTF-16, too many jobs) is one line in bounded time and
memory; every job is checked before any runs; duplicate outputs, two sources and fractional frames are refused."""

from __future__ import annotations

import json
import os

import pytest

from conftest import run_cli
from robustness_helpers import FAST, assert_clean, bounded
from robustness_helpers import work_fixture  # noqa: F401 (the fixture `work`)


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
