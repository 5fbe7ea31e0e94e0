"""BVH reading and writing: known values, round trips, the malformed set, and a mutation fuzz test."""

import math
import random
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from kinetween.data.bvh import load_bvh, read_bvh_text, save_bvh
from kinetween.data.bvh_channels import euler_to_quat_per_joint
from kinetween.data.kinematics import global_positions
from kinetween.data.rotations import euler_to_quat, quat_to_rotmat
from kinetween.errors import BVHError

FIXTURES = Path(__file__).parent / "fixtures"
REAL = sorted((FIXTURES / "real").glob("*.bvh"))
SYNTH_ROOT = FIXTURES / "synthetic_root_positions.bvh"
SYNTH_ALL = FIXTURES / "synthetic_all_positions.bvh"
SYNTHETIC = [SYNTH_ROOT, SYNTH_ALL]


def elementary(axis, angle_deg):
    a = np.deg2rad(angle_deg)
    c, s = math.cos(a), math.sin(a)
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def known_angle(j, axis, t, n):
    """The synthetic fixtures' angle of joint j about axis ("X", "Y", "Z") at frame t of n, in degrees."""
    k = "XYZ".index(axis)
    return float(f"{(20 + 10 * j + 7 * k) * math.sin(2 * math.pi * t / n + 0.5 * j + 1.3 * k):.4f}")


def test_synthetic_root_positions_has_known_layout_and_values():
    m = load_bvh(SYNTH_ROOT)
    sk = m.skeleton
    assert sk.names == ("Hips", "Spine", "Head", "LeftLeg", "LeftFoot", "RightLeg", "RightFoot")
    assert sk.parents == (-1, 0, 1, 0, 3, 0, 5)
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation")
    assert [sk.rotation_order(j) for j in range(7)] == ["YXZ", "XYZ", "ZYX", "YZX", "XZY", "YXZ", "ZXY"]
    assert sorted(sk.end_sites) == [2, 4, 6]
    np.testing.assert_array_equal(sk.end_sites[6], [0.5, -2.0, 12.0])
    np.testing.assert_array_equal(sk.offsets[1], [0.0, 10.5, -1.25])
    assert m.fps == 24.0 and m.num_frames == 12  # "Frame Time: 0.0416667" snaps to 24
    n = m.num_frames
    for t in range(n):
        root = [5.0 * t, 90 + 2 * math.sin(2 * math.pi * t / n), 3 * math.cos(2 * math.pi * t / n)]
        np.testing.assert_allclose(m.local_positions[t, 0], root, atol=5e-5)
        np.testing.assert_array_equal(m.local_positions[t, 1:], sk.offsets[1:])  # no position channels
        for j in range(7):
            order = sk.rotation_order(j)
            expected = elementary(order[0], known_angle(j, order[0], t, n))
            for axis in order[1:]:
                expected = expected @ elementary(axis, known_angle(j, axis, t, n))
            np.testing.assert_allclose(quat_to_rotmat(m.local_rotations[t, j]), expected, atol=1e-12)


def test_synthetic_all_positions_reads_positions_in_any_channel_arrangement():
    m = load_bvh(SYNTH_ALL)
    sk = m.skeleton
    assert sk.channels[3] == ("Yrotation",) and sk.channels[2][:2] == ("Xposition", "Xrotation")
    assert m.fps == 30.0 and m.num_frames == 9 and sorted(sk.end_sites) == [3, 4]
    n = m.num_frames
    for t in range(n):
        # Chest: offset (0, 15, 0), its channels move it by 0.25 sin(...): the values replace the offset.
        expected = [0.25 * math.sin(2 * math.pi * t / n + a + 1) + o for a, o in enumerate([0.0, 15.0, 0.0])]
        np.testing.assert_allclose(m.local_positions[t, 1], expected, atol=5e-5)
        np.testing.assert_array_equal(m.local_positions[t, 3], [25.0, 0.0, 0.0])  # Hand: offset only
        hand = elementary("Y", known_angle(3, "Y", t, n))
        np.testing.assert_allclose(quat_to_rotmat(m.local_rotations[t, 3]), hand, atol=1e-12)
        neck = elementary("Y", known_angle(4, "Y", t, n)) @ elementary("Z", known_angle(4, "Z", t, n)) \
            @ elementary("X", known_angle(4, "X", t, n))
        np.testing.assert_allclose(quat_to_rotmat(m.local_rotations[t, 4]), neck, atol=1e-12)


def test_per_joint_euler_matches_the_rotations_module():
    rng = np.random.default_rng(7)
    orders = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "ZXY"]
    angles = rng.uniform(-400, 400, size=(11, len(orders), 3))
    q = euler_to_quat_per_joint(angles, orders)
    for j, order in enumerate(orders):
        np.testing.assert_allclose(q[:, j], euler_to_quat(angles[:, j], order), atol=1e-14)
    one_order = euler_to_quat_per_joint(angles, ["YZX"] * len(orders))
    np.testing.assert_allclose(one_order, euler_to_quat(angles, "YZX"), atol=1e-14)


@pytest.mark.parametrize("path", REAL + SYNTHETIC, ids=lambda p: p.name)
def test_load_save_load_round_trip(path, tmp_path):
    a = load_bvh(path)
    out = tmp_path / "out.bvh"
    save_bvh(a, out)
    b = load_bvh(out)
    assert b.skeleton.names == a.skeleton.names and b.skeleton.parents == a.skeleton.parents
    assert b.skeleton.channels == a.skeleton.channels
    np.testing.assert_allclose(b.skeleton.offsets, a.skeleton.offsets, atol=1e-6)
    assert sorted(b.skeleton.end_sites) == sorted(a.skeleton.end_sites)
    for j, e in a.skeleton.end_sites.items():
        np.testing.assert_allclose(b.skeleton.end_sites[j], e, atol=1e-6)
    assert b.fps == a.fps and b.num_frames == a.num_frames
    np.testing.assert_allclose(global_positions(b), global_positions(a), atol=1e-4)
    np.testing.assert_allclose(b.local_positions, a.local_positions, atol=1e-6)
    assert list(tmp_path.iterdir()) == [out]  # no temp file left behind


def test_real_layout_is_six_channels_zxy_everywhere():
    m = load_bvh(REAL[0])
    assert m.skeleton.num_joints == 22 and m.fps == 30.0
    assert set(m.skeleton.channels) == {("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")}
    # The position channels of non-root joints equal the offsets (docs/reference.md section 2).
    np.testing.assert_allclose(m.local_positions[:, 2:], np.broadcast_to(m.skeleton.offsets[2:], (m.num_frames, 20, 3)),
                               atol=1e-3)


CRLF_TEXT = SYNTH_ROOT.read_bytes().decode()


def test_line_endings_and_whitespace_do_not_change_the_result():
    assert "\r\n" in CRLF_TEXT and "\t" in CRLF_TEXT
    a = read_bvh_text(CRLF_TEXT)
    b = read_bvh_text(CRLF_TEXT.replace("\r\n", "\n").replace("\t", "   "))
    c = read_bvh_text("\ufeff\n\n" + CRLF_TEXT.replace("\r\n", "\n\n"))  # BOM, blank lines
    for other in (b, c):
        np.testing.assert_array_equal(other.local_rotations, a.local_rotations)
        np.testing.assert_array_equal(other.local_positions, a.local_positions)


def test_channel_names_are_read_case_insensitively():
    text = SYNTH_ALL.read_text().replace("Yrotation\n", "YROTATION\n", 1)
    assert "YROTATION" in text
    m = read_bvh_text(text)
    assert m.skeleton.channels == load_bvh(SYNTH_ALL).skeleton.channels


def test_deep_hierarchy_does_not_hit_the_recursion_limit(tmp_path):
    depth = 3000
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 3 Xposition Yposition Zposition"]
    for j in range(1, depth):
        lines += [f"JOINT j{j}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"]
    lines += ["}"] * depth + ["MOTION", "Frames: 1", "Frame Time: 0.1", " ".join(["0"] * (depth + 2))]
    m = read_bvh_text("\n".join(lines))
    assert m.skeleton.num_joints == depth and m.skeleton.parents[-1] == depth - 2
    save_bvh(m, tmp_path / "deep.bvh")
    assert load_bvh(tmp_path / "deep.bvh").skeleton.parents == m.skeleton.parents


def test_python_float_spellings_that_numpy_rejects_are_read():
    text = SYNTH_ALL.read_text()
    head, _, body = text.partition("Frame Time: 0.0333333\n")
    mutated = head + "Frame Time: 0.0333333\n" + body.replace("1.0000 ", "1_0.0 ", 1)
    m = read_bvh_text(mutated)
    assert m.local_positions[0, 0, 0] == 10.0


# --- the malformed set --------------------------------------------------------------------------------------

MALFORMED = {  # file: (line, words the message must contain)
    "truncated_motion.bvh": (21, "5 frames declared, 3 found"),
    "truncated_crlf.bvh": (21, "5 frames declared, 3 found"),
    "truncated_mid_line.bvh": (21, "expected 9 channel values, got 4"),
    "wrong_value_count.bvh": (20, "frame 1: expected 9 channel values, got 8"),
    "extra_frames.bvh": (21, "more frame lines than the 2 declared"),
    "not_a_number.bvh": (21, "'abc' is not a number"),
    "nan_value.bvh": (20, "'nan' is not finite"),
    "inf_value.bvh": (19, "'-inf' is not finite"),
    "unknown_channel.bvh": (9, "unknown channel 'Wrotation'"),
    "unknown_channel_no_motion.bvh": (9, "unknown channel 'Wrotation'"),  # not "missing MOTION"
    "missing_hierarchy.bvh": (1, "missing HIERARCHY"),
    "empty.bvh": (1, "missing HIERARCHY"),
    "missing_motion.bvh": (15, "missing MOTION"),
    "missing_motion_keyword.bvh": (16, "expected MOTION"),
    "zero_frames.bvh": (17, "Frames: must be a positive integer"),
    "frames_not_finite.bvh": (17, "Frames: value 'inf' is not finite"),
    "missing_frame_time.bvh": (18, "expected 'Frame Time:'"),
    "zero_frame_time.bvh": (18, "Frame Time: must be positive"),
    "unclosed_brace.bvh": (15, "a brace is not closed"),
    "bad_offset.bvh": (8, "expected a number, got '-ten'"),
    "bad_channel_count.bvh": (9, "expected a count, got 'three'"),
}


def test_malformed_set_is_complete():
    assert sorted(p.name for p in (FIXTURES / "malformed").glob("*.bvh")) == sorted(MALFORMED)


@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_malformed_file_gives_one_line_error_with_path_and_line(name):
    path = FIXTURES / "malformed" / name
    line, words = MALFORMED[name]
    with pytest.raises(BVHError) as info:
        load_bvh(path)
    err = info.value
    assert err.line == line and err.path == str(path)
    assert str(err).startswith(f"{path}:{line}: ") and words in str(err)
    assert "\n" not in str(err) and "\r" not in str(err)


def test_missing_file_is_a_bvh_error(tmp_path):
    with pytest.raises(BVHError, match="cannot read file"):
        load_bvh(tmp_path / "nope.bvh")


def test_save_refuses_non_finite_values_and_writes_nothing(tmp_path):
    m = load_bvh(SYNTH_ALL)
    rot = m.local_rotations.copy()
    rot[3, 2, 0] = np.nan
    with pytest.raises(BVHError, match="non-finite"):
        save_bvh(m.with_frames(rot, m.local_positions), tmp_path / "x.bvh")
    assert list(tmp_path.iterdir()) == []


def test_save_to_an_unwritable_place_is_a_bvh_error(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(BVHError, match="cannot write"):
        save_bvh(load_bvh(SYNTH_ALL), tmp_path / "file" / "out.bvh")


# --- fuzz: mutations of a small real-derived file end in a Motion or a BVHError, nothing else ---------------

def _small_real_text(frames=3):
    text = REAL[0].read_text()
    head, _, rest = text.partition("MOTION")
    body = rest.splitlines()[3:3 + frames]
    return f"{head}MOTION\nFrames: {frames}\nFrame Time: 0.0333333\n" + "\n".join(body) + "\n"


SMALL = _small_real_text().encode()
SMALL_LINES = SMALL.count(b"\n")
TOKENS = [m.span() for m in re.finditer(rb"\S+", SMALL)]
NUMBERS = [m.span() for m in re.finditer(rb"-?[0-9][0-9.e+-]*", SMALL)]
OPEN = [m.start() for m in re.finditer(rb"{", SMALL)]
CLOSE = [m.start() for m in re.finditer(rb"}", SMALL)]
GARBAGE = [b"abc", b"1e999", b"--1", b"", b"nan", b"NaN", b"-inf", b"0x1F", b"1_0", b"\xc2\xbd", b"\xd9\xa1",
           b"{", b"}", b"\x00", b"\xff\xfe", b"1e-400", b"99999999999999999999", b"1.2.3"]


@st.composite
def mutated(draw):
    # Positions come from a Random seeded by hypothesis: its integers and sampled_from favour the first
    # bytes and tokens, which would mostly exercise "missing HIERARCHY".
    rnd = random.Random(draw(st.integers(0, 2**32 - 1)))
    data = bytearray(SMALL)
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["delete_token", "duplicate_line", "garbage", "truncate", "nan", "braces",
                                     "byte"]))
        if kind == "truncate":
            data = data[:rnd.randrange(len(data) + 1)]
            continue
        if not data:
            break
        if kind in ("delete_token", "garbage", "nan"):
            a, b = rnd.choice(TOKENS if kind == "delete_token" else NUMBERS)
            if b > len(data):
                continue
            new = {"delete_token": b"", "nan": rnd.choice([b"nan", b"NaN", b"-nan", b"inf"]),
                   "garbage": draw(st.sampled_from(GARBAGE) | st.binary(max_size=6))}[kind]
            data[a:b] = new
        elif kind == "duplicate_line":
            lines = bytes(data).split(b"\n")
            i = rnd.randrange(len(lines))
            lines.insert(i, lines[i])
            data = bytearray(b"\n".join(lines))
        elif kind == "braces":  # swap an opening with a closing brace, or turn one into the other
            i, k = rnd.choice(OPEN), rnd.choice(CLOSE)
            if max(i, k) < len(data):
                if rnd.random() < 0.5:
                    data[i], data[k] = data[k], data[i]
                else:
                    data[i] = ord("}")
        else:
            data[rnd.randrange(len(data))] = rnd.randrange(256)
    return bytes(data)


@settings(max_examples=150, deadline=3000, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_mutated_files_give_a_motion_or_a_bvh_error(data):
    text = data.decode("utf-8", errors="replace")
    try:
        m = read_bvh_text(text, "fuzz.bvh")
    except BVHError as err:
        event(re.sub(r"'.*'|[0-9]+", "_", str(err).split(": ", 1)[1]))
        assert str(err).startswith("fuzz.bvh:") and "\n" not in str(err)
        assert err.line is None or 1 <= err.line <= max(1, text.count("\n") + 1)
        return
    event("parsed")
    assert np.isfinite(m.local_rotations).all() and np.isfinite(m.local_positions).all()
    assert m.num_frames >= 1 and m.fps > 0
