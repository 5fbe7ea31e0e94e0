"""Issue 17, case 3, memory and time bombs: a slow clip or a huge rate, a huge frame list, a clip followed by 2 GB
of zeros, a file of zeros, deep nesting and too many joints are refused within seconds and bounded memory with one
line; parsing is linear in the joints; an error quotes only a prefix of a huge joint name."""

from __future__ import annotations

import shutil
import time

import pytest

from conftest import run_cli
from kinetween.data.bvh import load_bvh, read_bvh_text
from kinetween.errors import BVHError
from robustness_helpers import FAST, WALK, _with_frame_time, assert_clean, bounded
from robustness_helpers import work_fixture  # noqa: F401 (the fixture `work`)


# --- 3. memory and time bombs ------------------------------------------------------------------------------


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
