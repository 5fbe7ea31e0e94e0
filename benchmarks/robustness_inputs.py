"""The matrix's malformed inputs for benchmarks/robustness.py: BVH files (bad frame times, values of 1e308, a
100,000-deep or 20,000-wide hierarchy, a 6 MB joint name, binary, UTF-16, a 2 GB sparse file, a FIFO, ...), AMASS
.npz files (NaN, wrong shapes, objects, a zip bomb, ...) and two 95 MB valid inputs."""

from __future__ import annotations

import io
import os
import random
import shutil
import zipfile
from pathlib import Path

import numpy as np

from robustness_common import FIX, GB, WALK


def _frame_time(text: str, value: str) -> str:
    head, sep, rest = text.partition("Frame Time:")
    return head + sep + " " + value + "\n" + rest.split("\n", 1)[1]


def _chain(depth: int, nested: bool = True) -> str:
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 3 Xposition Yposition Zposition"]
    for j in range(1, depth):
        lines += [f"JOINT j{j}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"] + ([] if nested else ["}"])
    lines += ["}"] * (depth if nested else 1) + ["MOTION", "Frames: 1", "Frame Time: 0.1",
                                                 " ".join(["0"] * (depth + 2))]
    return "\n".join(lines) + "\n"


def _big_bvh(path: Path, target_mb: float) -> None:
    """A valid BVH of about ``target_mb`` MB: the walk clip's frames repeated."""
    text = WALK.read_text()
    head, _, rest = text.partition("MOTION")
    lines = rest.strip().splitlines()
    frame_time, frames = lines[1], [ln for ln in lines[2:] if ln.strip()]
    per = sum(len(f) + 1 for f in frames) / len(frames)
    n = int(target_mb * 1e6 / per)
    with open(path, "w") as f:
        f.write(f"{head}MOTION\nFrames: {n}\n{frame_time}\n")
        for i in range(n):
            f.write(frames[i % len(frames)] + "\n")


def _npz(path: Path, **arrays) -> Path:
    np.savez(path, **arrays)
    return path


def amass_arrays(T=60, seed=0):
    rng = np.random.default_rng(seed)
    return {"poses": rng.normal(0, 0.3, (T, 156)), "trans": np.cumsum(rng.normal(0, 0.01, (T, 3)), 0),
            "mocap_framerate": np.array(60.0), "betas": rng.normal(0, 1, 16), "gender": np.array("neutral")}


def _zip_bomb(path: Path, frames: int) -> None:
    """An .npz whose poses declare (frames, 156) float64 and really hold them, as zeros (a few MB compressed)."""
    from numpy.lib import format as npy

    header = io.BytesIO()
    npy.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (frames, 156)})
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("poses.npy", "w", force_zip64=True) as f:
            f.write(header.getvalue())
            chunk = bytes(1 << 22)
            left = frames * 156 * 8
            while left > 0:
                f.write(chunk[:min(left, len(chunk))])
                left -= len(chunk)
        for k, v in amass_arrays(2).items():
            if k != "poses":
                buf = io.BytesIO()
                np.save(buf, v)
                zf.writestr(f"{k}.npy", buf.getvalue())


def build_inputs(root: Path) -> dict[str, dict[str, Path]]:
    """{kind: {name: path}} of the matrix's inputs (kinds: bvh, npz, big)."""
    from kinetween.data.bvh import load_bvh, save_bvh

    d = root / "inputs"
    d.mkdir(parents=True)
    walk_text = WALK.read_text()
    bvh: dict[str, Path] = {}
    for p in sorted((FIX / "malformed").glob("*.bvh")):
        bvh[p.stem] = p
    bvh["walk"] = WALK

    def write(name, text=None, data=None):
        p = d / f"{name}.bvh"
        if data is not None:
            p.write_bytes(data)
        else:
            p.write_text(text)
        bvh[name] = p

    write("frame_time_1000", _frame_time(walk_text, "1000"))
    write("frame_time_1e-300", _frame_time(walk_text, "1e-300"))
    write("frame_time_1e-5", _frame_time(walk_text, "0.00001"))
    write("frame_time_neg", _frame_time(walk_text, "-0.03"))
    m = load_bvh(WALK)
    save_bvh(m.slice(0, 1), d / "one_frame.bvh")
    bvh["one_frame"] = d / "one_frame.bvh"
    save_bvh(m.slice(0, 2), d / "two_frames.bvh")
    bvh["two_frames"] = d / "two_frames.bvh"
    pos = m.local_positions.copy()
    pos[4, 1, 0] = 1e308
    save_bvh(m.with_frames(m.local_rotations, pos), d / "value_1e308.bvh")
    bvh["value_1e308"] = d / "value_1e308.bvh"
    write("rotation_1e308", walk_text.replace(walk_text.split("Frame Time:")[1].split("\n")[1].split()[4], "1e308", 1))
    write("deep_100k", _chain(100_000))
    write("deep_4000", _chain(4_000))
    write("wide_20k", _chain(20_000, nested=False))
    write("wide_10k", _chain(10_000, nested=False))
    name = "J" * 6_000_000
    write("long_name", walk_text.replace("JOINT Hips", f"JOINT {name}", 1).replace("JOINT Spine", f"JOINT {name}", 1))
    write("frames_1e9", walk_text.replace(walk_text.split("Frames:")[1].split("\n")[0], " 1000000000", 1))
    write("frames_1e30", walk_text.replace(walk_text.split("Frames:")[1].split("\n")[0], " 1e30", 1))
    write("channels_huge", walk_text.replace("CHANNELS 6", "CHANNELS 99999999999", 1))
    write("binary", data=random.Random(1).randbytes(65536))
    write("utf16", data=walk_text.encode("utf-16"))
    write("nul_bytes", data=walk_text.encode().replace(b"\n", b"\n\x00", 40))
    write("empty_file", "")
    write("only_motion", "MOTION\nFrames: 1\nFrame Time: 0.1\n0\n")
    write("huge_line", walk_text.split("MOTION")[0] + "MOTION\nFrames: 1\nFrame Time: 0.03\n" + "1 " * 5_000_000 + "\n")
    shutil.copy(WALK, d / "zeros_after_clip.bvh")
    with open(d / "zeros_after_clip.bvh", "r+b") as f:
        f.truncate(2 * GB)
    bvh["zeros_after_clip"] = d / "zeros_after_clip.bvh"
    with open(d / "sparse_2gb.bvh", "wb") as f:
        f.truncate(2 * GB)
    bvh["sparse_2gb"] = d / "sparse_2gb.bvh"
    os.mkfifo(d / "fifo.bvh")
    bvh["fifo"] = d / "fifo.bvh"
    (d / "folder.bvh").mkdir()
    bvh["folder"] = d / "folder.bvh"
    bvh["missing"] = d / "missing.bvh"

    npz: dict[str, Path] = {}
    ok = amass_arrays()
    npz["amass_ok"] = _npz(d / "amass_ok.npz", **ok)
    npz["amass_nan"] = _npz(d / "amass_nan.npz", **dict(ok, poses=np.where(np.eye(60, 156) > 0, np.nan, ok["poses"])))
    npz["amass_trans_1e308"] = _npz(d / "amass_trans_1e308.npz", **dict(ok, trans=np.full((60, 3), 1e308)))
    npz["amass_poses_1e300"] = _npz(d / "amass_poses_1e300.npz", **dict(ok, poses=np.full((60, 156), 1e300)))
    npz["amass_fps0"] = _npz(d / "amass_fps0.npz", **dict(ok, mocap_framerate=np.array(0.0)))
    npz["amass_fps_1e300"] = _npz(d / "amass_fps_1e300.npz", **dict(ok, mocap_framerate=np.array(1e300)))
    npz["amass_shape"] = _npz(d / "amass_shape.npz", **dict(ok, poses=ok["poses"][:, :100]))
    npz["amass_T0"] = _npz(d / "amass_T0.npz", **dict(ok, poses=np.zeros((0, 156)), trans=np.zeros((0, 3))))
    npz["amass_strings"] = _npz(d / "amass_strings.npz", **dict(ok, poses=np.array([["a"] * 156] * 3)))
    npz["amass_no_trans"] = _npz(d / "amass_no_trans.npz", **{k: v for k, v in ok.items() if k != "trans"})
    np.savez(d / "amass_object.npz", **dict(ok, poses=np.array([None, 1], dtype=object)))
    npz["amass_object"] = d / "amass_object.npz"
    (d / "amass_notzip.npz").write_bytes(random.Random(2).randbytes(5000))
    npz["amass_notzip"] = d / "amass_notzip.npz"
    np.save(d / "amass_npy.npy", ok["poses"])
    os.replace(d / "amass_npy.npy", d / "amass_npy.npz")
    npz["amass_npy"] = d / "amass_npy.npz"
    _zip_bomb(d / "amass_zipbomb.npz", 1_700_000)  # declares 2.1 GB, holds it as zeros
    npz["amass_zipbomb"] = d / "amass_zipbomb.npz"
    with zipfile.ZipFile(d / "amass_members.npz", "w") as zf:
        for i in range(3000):
            zf.writestr(f"x{i}.npy", b"")
    npz["amass_members"] = d / "amass_members.npz"
    data = bytearray((d / "amass_ok.npz").read_bytes())
    data[len(data) // 3] ^= 0xFF
    (d / "amass_flipped.npz").write_bytes(bytes(data))
    npz["amass_flipped"] = d / "amass_flipped.npz"

    big: dict[str, Path] = {}
    _big_bvh(d / "big_95mb.bvh", 95)
    big["big_95mb.bvh"] = d / "big_95mb.bvh"
    T = int(95e6 / (156 * 8))
    np.savez(d / "big_95mb.npz", **amass_arrays(T))
    big["big_95mb.npz"] = d / "big_95mb.npz"
    return {"bvh": bvh, "npz": npz, "big": big}
