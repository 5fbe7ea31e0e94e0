"""The ``info`` and ``convert`` subcommands: results, resampling, and one-line errors that leave nothing behind."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kinetween.cli import main
from kinetween.data.bvh import load_bvh
from kinetween.data.kinematics import global_positions

FIXTURES = Path(__file__).parent / "fixtures"
REAL = sorted((FIXTURES / "real").glob("*.bvh"))
SYNTH_ROOT = FIXTURES / "synthetic_root_positions.bvh"
MALFORMED = sorted((FIXTURES / "malformed").glob("*.bvh"))


@pytest.mark.parametrize("path", MALFORMED, ids=lambda p: p.name)
def test_convert_of_a_malformed_file_fails_with_one_line_and_writes_nothing(path, tmp_path, capsys):
    out = tmp_path / "out.bvh"
    assert main(["convert", str(path), str(out)]) == 1
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and re.match(rf"kinetween: error: {re.escape(str(path))}:[0-9]+: \S", lines[0])
    assert "Traceback" not in captured.err and captured.out == ""
    assert list(tmp_path.iterdir()) == []


def test_info_of_a_malformed_file_fails_too(capsys):
    assert main(["info", str(FIXTURES / "malformed" / "nan_value.bvh")]) == 1
    assert capsys.readouterr().err.startswith("kinetween: error: ")


def test_convert_of_a_missing_file_and_to_an_unwritable_place(tmp_path, capsys):
    assert main(["convert", str(tmp_path / "none.bvh"), str(tmp_path / "o.bvh")]) == 1
    assert "cannot read file" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    assert main(["convert", str(SYNTH_ROOT), str(tmp_path / "file" / "o.bvh")]) == 1
    err = capsys.readouterr().err
    assert "cannot write file" in err and len(err.splitlines()) == 1


def test_convert_keeps_the_motion(tmp_path, capsys):
    out = tmp_path / "copy.bvh"
    assert main(["convert", str(SYNTH_ROOT), str(out)]) == 0
    assert "12 frames at 24 fps" in capsys.readouterr().out
    a, b = load_bvh(SYNTH_ROOT), load_bvh(out)
    assert b.skeleton.channels == a.skeleton.channels and b.fps == 24
    np.testing.assert_allclose(global_positions(b), global_positions(a), atol=1e-4)


def test_convert_to_15_fps_keeps_every_second_frame(tmp_path):
    src = REAL[-1]
    out = tmp_path / "half.bvh"
    assert main(["convert", str(src), str(out), "--fps", "15"]) == 0
    a, b = load_bvh(src), load_bvh(out)
    assert a.fps == 30 and b.fps == 15
    assert b.num_frames == (a.num_frames + 1) // 2
    np.testing.assert_allclose(global_positions(b), global_positions(a)[::2], atol=1e-4)


def test_resample_to_half_the_rate_selects_frames_exactly():
    m = load_bvh(REAL[0])
    rotations, positions = m.local_rotations.copy(), m.local_positions.copy()
    half = m.resample(15)
    assert half.fps == 15 and half.num_frames == (m.num_frames + 1) // 2
    np.testing.assert_array_equal(half.local_rotations, m.local_rotations[::2])
    np.testing.assert_array_equal(half.local_positions, m.local_positions[::2])
    odd = m.resample(15, phase=1)
    np.testing.assert_array_equal(odd.local_rotations, m.local_rotations[1::2])
    assert m.fps == 30  # the input is untouched
    np.testing.assert_array_equal(m.local_rotations, rotations)
    np.testing.assert_array_equal(m.local_positions, positions)


@pytest.mark.parametrize("path,joints,end_sites", [(REAL[0], 22, None), (SYNTH_ROOT, 7, 3)],
                         ids=["real", "synthetic"])
def test_info_json(path, joints, end_sites, capsys):
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    m = load_bvh(path)
    assert info["joints"] == joints == m.skeleton.num_joints
    assert info["frames"] == m.num_frames and info["fps"] == m.fps
    assert list(info["channels"]) == list(m.skeleton.names)
    if end_sites is not None:
        assert info["end_sites"] == end_sites
        assert info["hierarchy"]["LeftFoot"] == "LeftLeg" and info["hierarchy"]["Hips"] is None


def test_info_text(capsys):
    assert main(["info", str(SYNTH_ROOT)]) == 0
    out = capsys.readouterr().out
    assert "12 frames at 24 fps" in out and "7 joints" in out and "Yrotation Xrotation Zrotation" in out


def test_python_m_kinetween_smoke(tmp_path):
    bad = FIXTURES / "malformed" / "truncated_motion.bvh"
    run = subprocess.run([sys.executable, "-m", "kinetween", "convert", str(bad), str(tmp_path / "o.bvh")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 1
    assert run.stderr.strip() == f"kinetween: error: {bad}:21: truncated MOTION: 5 frames declared, 3 found"
