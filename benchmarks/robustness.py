"""Hostile-user robustness (issue 17): a matrix of malformed files, bad arguments, faults and a full disk run through
the CLI, and a fuzz of every loader, counted.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/robustness.py [--fuzz 10000] [--subprocess 40] [--quick]

CLI matrix: every case is ``kinetween.cli.main(argv)`` in this process (fast; a SIGALRM after --timeout seconds
counts a hang), plus a seeded sample of the cases again as ``python -m kinetween`` subprocesses (tracebacks as
a user would see them, and each process's peak RSS, the large-input cases included). For each run: clean error
(exit 1/2 with exactly one ``... error: ...`` line on stderr and no traceback), success, traceback, hang; the
inputs' identity (inode, size, mtime, and content for small files) before and after (a change is a clobbered
input); and what an error left in the output folder (it must be empty).

Fuzz: --fuzz files split over the loaders (BVH 40 %, AMASS .npz 20 %, job lists 20 %, checkpoints 20 %), each a
seeded mutation of a valid file written to disk and read by the loader under a 5 s alarm: the loader's own
error (a KinetweenError), or a result that is valid (a finite motion that round-trips through save_bvh, a job
list, a model), else a traceback. Peak memory is this process's maximum RSS.

Exit status 0 only when tracebacks, hangs, clobbered inputs and files left behind are all 0 and every peak
memory figure for inputs under 100 MB is under 1 GB.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import random
import resource
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FIX = REPO / "tests" / "fixtures"
REAL = sorted((FIX / "real").glob("*.bvh"))
WALK = FIX / "real" / "dataset-1_walk_happy_002.bvh"
RUNCLIP = FIX / "real" / "dataset-2_run_active_001.bvh"
SHIPPED = REPO / "src" / "kinetween" / "assets" / "model"
SHARED = [REPO.parent / "shared" / "data" / "samples", REPO.parent / "shared" / "data" / "bandai_namco"]  # if beside the repo
GB = 1 << 30


class Hang(BaseException):
    pass


@contextlib.contextmanager
def alarm(seconds: float):
    def fire(*_):
        raise Hang()

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


# --- inputs ------------------------------------------------------------------------------------------------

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


def _amass_arrays(T=60, seed=0):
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
        for k, v in _amass_arrays(2).items():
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
    ok = _amass_arrays()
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
    np.savez(d / "big_95mb.npz", **_amass_arrays(T))
    big["big_95mb.npz"] = d / "big_95mb.npz"
    return {"bvh": bvh, "npz": npz, "big": big}


def tiny_checkpoint(folder: Path, resumable: bool = True) -> Path:
    """A small, valid checkpoint on the shipped model's skeleton and features (random weights of a tiny model)."""
    import dataclasses

    import torch

    from kinetween.config import config_from_json, get_preset
    from kinetween.model.denoiser import Denoiser
    from kinetween.training.checkpoint import read_config, save_checkpoint

    meta = read_config(SHIPPED)
    cfg = get_preset("tiny")
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, feature_dim=meta["config"]["model"]["feature_dim"],
                                                             window=meta["data"]["window"]))
    torch.manual_seed(0)
    model = Denoiser(cfg.model)
    kw = {}
    if resumable:
        opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
        for p in model.parameters():
            p.grad = torch.zeros_like(p)
        opt.step()
        kw = dict(model_state=model.state_dict(), optimizer=opt, np_rng=np.random.default_rng(0))
    save_checkpoint(folder, config=cfg, data=meta["data"], ema_state=model.state_dict(),
                    info={"step": 1, "best_val": 1.0, "train_seconds": 0.0, "world_size": 1}, **kw)
    config_from_json(read_config(folder)["config"])
    return folder


# --- one run -----------------------------------------------------------------------------------------------

@dataclass
class Case:
    name: str
    argv: list
    inputs: list = field(default_factory=list)  # paths that must be unchanged
    expect: str = "error"  # "error", "ok" or "any"
    setup: object = None  # callable(out_dir) before the run
    subprocess_ok: bool = True
    env: dict | None = None


@dataclass
class Tally:
    runs: int = 0
    ok: int = 0
    clean: int = 0
    unclean: int = 0
    tracebacks: int = 0
    hangs: int = 0
    clobbered: int = 0
    left: int = 0
    unexpected_ok: int = 0
    slowest: tuple = (0.0, "")
    notes: list = field(default_factory=list)

    def note(self, what):
        if len(self.notes) < 40:
            self.notes.append(what)


def _identity(paths) -> dict:
    out = {}
    for p in paths:
        p = Path(p)
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            out[str(p)] = None
            continue
        digest = None
        if stat.S_ISREG(st.st_mode) and st.st_size < (1 << 20):
            digest = hashlib.sha256(p.read_bytes()).hexdigest()
        out[str(p)] = (st.st_ino, st.st_size, st.st_mtime_ns, stat.S_IMODE(st.st_mode), digest)
    return out


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip() and "%|" not in ln
            and "Warning" not in ln and not ln.startswith("  warnings.warn")]


def classify(rc, err: str, crashed: bool, hung: bool) -> str:
    if hung:
        return "hang"
    if crashed or "Traceback (most recent call last)" in err:
        return "traceback"
    if rc == 0:
        return "ok"
    lines = _error_lines(err)
    errors = [ln for ln in lines if ": error: " in ln]
    if rc in (1, 2) and len(errors) == 1 and errors[0] == lines[-1] and errors[0].startswith("kinetween"):
        return "clean"
    return "unclean"


def run_inprocess(case: Case, out: Path, timeout: float):
    from kinetween.cli import main

    argv = [str(a).replace("{out}", str(out)) for a in case.argv]
    o, e = io.StringIO(), io.StringIO()
    crashed = hung = False
    rc = None
    t0 = time.perf_counter()
    try:
        with alarm(timeout), contextlib.redirect_stdout(o), contextlib.redirect_stderr(e), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                rc = main(argv)
            except SystemExit as ex:
                rc = ex.code
    except Hang:
        hung = True
    except BaseException:  # noqa: BLE001 - that is what is counted
        crashed = True
        e.write(traceback.format_exc())
    return rc, o.getvalue(), e.getvalue(), crashed, hung, time.perf_counter() - t0


# The process's own peak: VmHWM (ru_maxrss would include the parent's size at fork, kept across exec on Linux).
_WRAPPER = ("import atexit, os, resource, sys\n"
            "def peak():\n"
            "    try:\n"
            "        return next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmHWM:'))\n"
            "    except (OSError, StopIteration):\n"
            "        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
            "atexit.register(lambda: open(os.environ['KT_RSS'], 'w').write(str(peak())))\n"
            "from kinetween.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")


def run_subprocess(case: Case, out: Path, timeout: float):
    argv = [str(a).replace("{out}", str(out)) for a in case.argv]
    rss_file = out.parent / f".rss-{out.name}"
    env = dict(os.environ, OMP_NUM_THREADS="1", KT_RSS=str(rss_file), **(case.env or {}))
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-c", _WRAPPER, *argv], capture_output=True, text=True, timeout=timeout,
                           env=env, cwd=out)
        rc, o, e, hung = p.returncode, p.stdout, p.stderr, False
    except subprocess.TimeoutExpired as ex:
        rc, o, e, hung = None, "", (ex.stderr or b"").decode() if isinstance(ex.stderr, bytes) else (ex.stderr or ""), True
    rss = float(rss_file.read_text()) / 1024 if rss_file.exists() else float("nan")
    rss_file.unlink(missing_ok=True)
    return rc, o, e, False, hung, time.perf_counter() - t0, rss


def account(t: Tally, case: Case, out: Path, before: dict, rc, err, crashed, hung, seconds, pre=()) -> str:
    kind = classify(rc, err, crashed, hung)
    t.runs += 1
    if seconds > t.slowest[0]:
        t.slowest = (seconds, case.name)
    if kind == "ok":
        t.ok += 1
        if case.expect == "error":
            t.unexpected_ok += 1
            t.note(f"succeeded, expected an error: {case.name}")
    elif kind == "clean":
        t.clean += 1
        left = [p.name for p in out.iterdir() if p.name not in pre] if out.is_dir() else []
        if left:
            t.left += 1
            t.note(f"left {left[:3]} after an error: {case.name}")
        if case.expect == "ok":
            t.note(f"failed, expected success: {case.name}: {_error_lines(err)[-1][:200]}")
    elif kind == "unclean":
        t.unclean += 1
        t.note(f"unclean error: {case.name}: {err.strip()[-300:]!r}")
    elif kind == "traceback":
        t.tracebacks += 1
        t.note(f"TRACEBACK: {case.name}: {err.strip().splitlines()[-1][:300] if err.strip() else '?'}")
    else:
        t.hangs += 1
        t.note(f"HANG: {case.name}")
    after = _identity(before)
    changed = [p for p in before if before[p] != after[p]]
    if changed:
        t.clobbered += 1
        t.note(f"CLOBBERED {changed}: {case.name}")
    return kind


# --- the matrix --------------------------------------------------------------------------------------------

FAST = ["--num-inference-steps", "2"]


def _jobs_cases(root: Path, walk: Path) -> list[Case]:
    d = root / "jobs"
    d.mkdir()
    good = {"clip": str(walk), "keyframes": "0,20", "out": "{out}/a.bvh"}
    variants = {
        "keyframes int": {"keyframes": 5}, "keyframes floats": {"keyframes": [1.5, 3]},
        "keyframes bools": {"keyframes": [True, 3]}, "keyframes object": {"keyframes": {"a": 1}},
        "keyframes empty list": {"keyframes": []}, "keyframes 1e30": {"keyframes": [0, 10**30]},
        "keyframes 0-99999999": {"keyframes": "0-99999999"}, "keyframes garbage": {"keyframes": "0,x"},
        "keyframes null": {"keyframes": None}, "keyframes twice": {"keyframes": "0,5,5"},
        "start_frame 1.7": {"start_frame": 1.7}, "start_frame string": {"start_frame": "3"},
        "start_frame negative": {"start_frame": -2}, "start_frame huge": {"start_frame": 10**20},
        "length 0.5": {"length": 0.5}, "length huge": {"length": 10**12}, "length negative": {"length": -5},
        "seed 2**70": {"seed": 2**70}, "seed string": {"seed": "x"}, "seed negative": {"seed": -1},
        "out int": {"out": 3}, "out list": {"out": ["a.bvh"]}, "out gif": {"out": "{out}/a.gif"},
        "out empty": {"out": ""}, "out missing": {"out": None}, "clip int": {"clip": 7},
        "clip missing file": {"clip": str(d / "nope.bvh")}, "clip and poses": {"poses": str(walk), "at": [0]},
        "no source": {"clip": None}, "unknown key": {"bogus": 1}, "out is the clip": {"out": str(walk)},
        "past the clip end": {"keyframes": "0,5000", "length": 5001},
    }
    cases = []
    for name, change in variants.items():
        job = {k: v for k, v in dict(good, **change).items() if v is not None}
        jobs = [dict(good, out="{out}/first.bvh"), job]
        path = d / f"{name.replace(' ', '_').replace('*', '')}.json"
        path.write_text(json.dumps(jobs))
        cases.append(Case(f"jobs: {name}", ["inbetween", "--jobs", "{out}/jobs.json", *FAST], [walk],
                          setup=lambda out, path=path: (out / "jobs.json").write_text(path.read_text().replace(
                              "{out}", str(out)))))
    for name, data in {"binary": random.Random(3).randbytes(4000), "nested 100k": b"[" * 100_000 + b"]" * 100_000,
                       "object": b"{}", "empty list": b"[]", "empty": b"", "utf16": "[{}]".encode("utf-16"),
                       "3000 jobs": ("[" + "{}," * 2999 + "{}]").encode(), "nul": b"\x00" * 100,
                       "huge int": b'[{"clip": "a.bvh", "keyframes": [1' + b"0" * 5000 + b'], "out": "b.bvh"}]',
                       "deep string": b'["' + b"\\\\" * 100_000 + b'"]', "sparse 2 GB": None}.items():
        def setup(out, data=data):
            if data is None:
                with open(out / "jobs.json", "wb") as f:
                    f.truncate(2 * GB)
            else:
                (out / "jobs.json").write_bytes(data)
        cases.append(Case(f"jobs file: {name}", ["inbetween", "--jobs", "{out}/jobs.json"], setup=setup))
    # duplicates and an output that is another job's input
    dup = [dict(good, out="{out}/a.bvh"), dict(good, out="{out}/./a.bvh")]
    cases.append(Case("jobs: duplicate outputs", ["inbetween", "--jobs", "{out}/jobs.json"],
                      setup=lambda out: (out / "jobs.json").write_text(json.dumps(dup).replace("{out}", str(out)))))
    cases.append(Case("jobs: valid", ["inbetween", "--jobs", "{out}/jobs.json", *FAST], [walk], expect="ok",
                      setup=lambda out: (out / "jobs.json").write_text(json.dumps(
                          [dict(good, out=str(out / "a.bvh")), dict(good, keyframes=[0, 30], out=str(out / "b.bvh"))]))))
    return cases


def _checkpoint_cases(root: Path, walk: Path, dataset: Path | None) -> list[Case]:
    """Corrupt checkpoints, for sampling (--checkpoint) and for train --resume."""
    base = tiny_checkpoint(root / "ckpt_base")
    variants = {}

    def variant(name, fn, sums=True):
        d = root / "ckpts" / name.replace(" ", "_")
        shutil.copytree(base, d)
        fn(d)
        if not sums:
            (d / "SHA256SUMS").unlink(missing_ok=True)
        variants[name] = d

    def flip(name, offset=None):
        def fn(d):
            data = bytearray((d / name).read_bytes())
            data[len(data) // 2 if offset is None else offset] ^= 1
            (d / name).write_bytes(bytes(data))
        return fn

    def jedit(name, edit):
        def fn(d):
            obj = json.loads((d / name).read_text())
            obj = edit(obj) or obj
            (d / name).write_text(json.dumps(obj))
        return fn

    for sums in (True, False):
        tag = "" if sums else " (no sums)"
        variant("weights flipped" + tag, flip("model.safetensors"), sums)
        variant("weights header" + tag, flip("model.safetensors", 3), sums)
        variant("weights truncated" + tag, lambda d: (d / "model.safetensors").write_bytes(
            (d / "model.safetensors").read_bytes()[:1000]), sums)
        variant("config Xporition" + tag, jedit("config.json", lambda m: m["data"]["skeleton"]["channels"][0].__setitem__(
            0, "Xporition")), sums)
        variant("config fps -1" + tag, jedit("config.json", lambda m: m["data"].update(fps=-1)), sums)
        variant("config window 1e9" + tag, jedit("config.json", lambda m: m["data"].update(window=10**9)), sums)
        variant("config list" + tag, jedit("config.json", lambda m: [m]), sums)
        variant("config missing layout" + tag, jedit("config.json", lambda m: m["data"].pop("layout") and None), sums)
        variant("config d_model 1e6" + tag, jedit("config.json", lambda m: m["config"]["model"].update(
            d_model=10**6, num_heads=1)), sums)
        variant("config bad utf-8" + tag, lambda d: (d / "config.json").write_bytes(b'{"a": "\xff"}'), sums)
        variant("state.json bad utf-8" + tag, lambda d: (d / "state.json").write_bytes(b'{"info": "\xff"}'), sums)
        variant("state.json no param_groups" + tag, jedit("state.json", lambda s: s.pop("param_groups") and None), sums)
        variant("train_state header" + tag, flip("train_state.safetensors", 2), sums)
    variant("sums garbage", lambda d: (d / "SHA256SUMS").write_text("not a checksum\n"))
    variant("config missing", lambda d: (d / "config.json").unlink())
    variant("weights missing", lambda d: (d / "model.safetensors").unlink())
    cases = []
    for name, d in variants.items():
        # Sampling reads config.json and model.safetensors only; a flipped bit inside the weights is invisible
        # without SHA256SUMS.
        unseen = "state" in name or name == "weights flipped (no sums)"
        cases.append(Case(f"checkpoint: {name}", ["inbetween", "--checkpoint", d, "--clip", walk, "--keyframes", "0,20",
                                                  "--out", "{out}/o.bvh", *FAST], [walk, *d.iterdir()],
                          expect="any" if unseen else "error"))
        if dataset is not None and "sums garbage" not in name:
            def setup(out, d=d):
                shutil.copytree(d, out / "run" / "last")
            cases.append(Case(f"resume: {name}", ["train", "--data", dataset, "--out", "{out}/run", "--config", "tiny",
                                                  "--resume", "--steps", "3"], [dataset / "arrays.npz"], setup=setup,
                              expect="any"))
    cases.append(Case("checkpoint: valid", ["inbetween", "--checkpoint", base, "--clip", walk, "--keyframes", "0,20",
                                            "--out", "{out}/o.bvh", *FAST], [walk], expect="ok"))
    return cases


def _disk_full_cases(walk: Path, tmpfs: Path | None, dataset: Path | None) -> list[Case]:
    """Outputs on a full disk: a 1 MB tmpfs when this process may mount one, else a file size limit."""
    cmds = {
        "render gif": ["render", walk, "--out", "{out}/o.gif"],
        "render mp4": ["render", walk, "--out", "{out}/o.mp4"],
        "render png": ["render", walk, "--out", "{out}/o.png"],
        "convert bvh": ["convert", walk, "{out}/o.bvh", "--fps", "120"],
        "convert glb": ["convert", walk, "{out}/o.glb", "--fps", "120"],
        "inbetween --gif": ["inbetween", "--clip", walk, "--keyframes", "0,30", "--out", "{out}/o.bvh", "--gif", *FAST],
        "inbetween --samples 3": ["inbetween", "--clip", walk, "--keyframes", "0,30", "--out", "{out}/o.bvh", "--samples",
                                  "3", "--length", "300", *FAST],  # on 1 MB: two of the three fit
        "prepare": ["prepare", *REAL, "--out", "{out}/ds", "--workers", "1"],
    }
    if dataset is not None:
        cmds["train"] = ["train", "--data", dataset, "--out", "{out}/run", "--config", "tiny", "--steps", "2"]
    cases = []
    for name, argv in cmds.items():
        size = "1m" if "samples" in name else "16k" if "mp4" in name else "64k"
        cases.append(Case(f"disk full: {name}", argv, [walk], subprocess_ok=False,
                          setup=(f"tmpfs:{size}" if tmpfs else "fsize")))
    return cases


def build_matrix(root: Path, inputs, dataset: Path | None, tmpfs) -> list[Case]:
    bvh, npz = inputs["bvh"], inputs["npz"]
    walk = bvh["walk"]
    cases: list[Case] = []
    valid = {"walk", "one_frame", "two_frames", "frame_time_1e-5", "deep_4000", "wide_10k", "frame_time_1000",
             "value_1e308", "rotation_1e308"}  # valid files (extreme ones: each command decides)
    for name, p in bvh.items():
        heavy = name in ("deep_4000", "wide_10k")
        exp = "any" if name in valid else "error"
        cmds = {
            "info": ["info", p], "info --json": ["info", p, "--json"],
            "convert bvh": ["convert", p, "{out}/o.bvh"], "convert glb": ["convert", p, "{out}/o.glb"],
            "convert --fps 60": ["convert", p, "{out}/o.bvh", "--fps", "60"],
            "render png": ["render", p, "--out", "{out}/o.png"],
            "inbetween --clip": ["inbetween", "--clip", p, "--keyframes", "0,20", "--out", "{out}/o.bvh", *FAST],
            "inbetween --poses": ["inbetween", "--poses", p, "--at", "0", "--out", "{out}/o.bvh", *FAST],
            "stitch": ["stitch", walk, p, "--transition", "10", "--out", "{out}/o.bvh", *FAST],
        }
        if heavy:
            cmds = {k: v for k, v in cmds.items() if k in ("info", "convert bvh", "inbetween --clip")}
        for cname, argv in cmds.items():
            cases.append(Case(f"{name}: {cname}", argv, [p] if p.exists() else [], expect=exp))
        if name in ("frame_time_1000", "value_1e308", "binary", "walk"):
            cases.append(Case(f"{name}: prepare", ["prepare", p, "--out", "{out}/ds", "--workers", "1"], [p], expect=exp))
    for name, p in npz.items():
        exp = "any" if name == "amass_ok" else "error"
        for cname, argv in {"convert bvh": ["convert", p, "{out}/o.bvh"], "convert glb": ["convert", p, "{out}/o.glb"],
                            "convert --fps 30": ["convert", p, "{out}/o.bvh", "--fps", "30"],
                            "inbetween --clip": ["inbetween", "--clip", p, "--keyframes", "0,20", "--out",
                                                 "{out}/o.bvh", *FAST],
                            "stitch": ["stitch", p, p, "--transition", "10", "--out", "{out}/o.bvh", *FAST],
                            "convert --body-model": ["convert", npz["amass_ok"], "{out}/o.bvh", "--body-model", p]}.items():
            cases.append(Case(f"{name}: {cname}", argv, [p], expect=exp if cname != "convert --body-model" else "error"))
    # bad arguments
    ib = ["inbetween", "--clip", walk, "--keyframes", "0,10", "--out", "{out}/o.bvh"]
    st = ["stitch", walk, RUNCLIP, "--transition", "10", "--out", "{out}/s.bvh"]
    tr = ["train", "--data", dataset or "{out}/none", "--out", "{out}/run", "--config", "tiny"]
    bad_values = ["-15", "nan", "inf", "-inf", "0", "1e6", "1e-300", "x", "", "1e309"]
    for v in bad_values:
        for base, what in ((["convert", walk, "{out}/o.bvh"], "convert"), (["render", walk, "--out", "{out}/o.gif"],
                                                                           "render"), (ib, "inbetween"), (st, "stitch"),
                           (["prepare", walk, "--out", "{out}/ds"], "prepare")):
            cases.append(Case(f"{what} --fps {v}", [*base, "--fps", v], [walk]))
    for flag, values in {"--samples": ["-3", "0", "101", "1.5", "x", "1e9"], "--length": ["-5", "0", "10001", "1e9"],
                         "--start-frame": ["-1", "100000", "x"], "--seed": ["-1", "1" + "0" * 30, "x"],
                         "--eta": ["nan", "-1", "2"], "--num-inference-steps": ["-1", "100000", "x"],
                         "--blend-frames": ["-1", "1e9"], "--keyframes": ["0-99999999", "0,99999999", "5-3", "x",
                                                                          "", "-5", "0" * 200_000],
                         "--device": ["cuda", "cuda:0", "cuda:9", "mps", "foo", "cpu:1", ""]}.items():
        for v in values:
            argv = [a for a in ib]
            if flag == "--keyframes":
                argv[argv.index("--keyframes") + 1] = v
            else:
                argv += [flag, v]
            cases.append(Case(f"inbetween {flag} {v[:20]}", argv, [walk]))
    cases.append(Case("inbetween --samples 100 --length 10000", [*ib, "--samples", "100", "--length", "10000"], [walk]))
    cases.append(Case("inbetween --clip and --poses", [*ib, "--poses", walk], [walk]))
    cases.append(Case("inbetween no source", ["inbetween", "--out", "{out}/o.bvh"]))
    cases.append(Case("inbetween --out is the clip", ["inbetween", "--clip", "{out}/c.bvh", "--keyframes", "0,10",
                                                      "--out", "{out}/c.bvh"], ["{out}/c.bvh"],
                      setup=lambda out: shutil.copy(walk, out / "c.bvh")))
    cases.append(Case("convert IN IN", ["convert", "{out}/c.bvh", "{out}/c.bvh"], ["{out}/c.bvh"],
                      setup=lambda out: shutil.copy(walk, out / "c.bvh")))
    cases.append(Case("stitch --out is a clip", ["stitch", "{out}/c.bvh", walk, "--transition", "10", "--out",
                                                 "{out}/c.bvh"], ["{out}/c.bvh"], setup=lambda out: shutil.copy(walk, out / "c.bvh")))
    for ext in ("gif", "txt", "", "png", "mp4", "json"):
        cases.append(Case(f"convert to .{ext}", ["convert", walk, f"{{out}}/o.{ext}" if ext else "{out}/o"], [walk]))
        cases.append(Case(f"inbetween --out .{ext}", ["inbetween", "--clip", walk, "--keyframes", "0,10", "--out",
                                                      f"{{out}}/o.{ext}" if ext else "{out}/o"], [walk]))
    for flag, values in {"--context": ["0", "-1", "1001", "x"], "--transition": ["0", "-3", "10001", "x"]}.items():
        for v in values:
            argv = list(st)
            if flag == "--transition":
                argv[argv.index("--transition") + 1] = v
            else:
                argv += [flag, v]
            cases.append(Case(f"stitch {flag} {v}", argv, [walk]))
    cases.append(Case("stitch one clip", ["stitch", walk, "--transition", "10", "--out", "{out}/s.bvh"], [walk]))
    for flag, values in {"--batch-size": ["0", "-1", "x"], "--lr": ["nan", "0", "-1", "inf"], "--steps": ["0", "-5", "x"],
                         "--device": ["cuda", "mps", "foo"], "--seed": ["-1"], "--config": ["nope"],
                         "--set": ["train.steps=0", "train.lr=nan", "train.batch_size=0", "model.d_model=-1",
                                   "train.bogus=1", "noequals", "train.keyframe_mixture={\"x\":1}",
                                   "diffusion.num_steps=0", "train.ema_decay=2"]}.items():
        for v in values:
            cases.append(Case(f"train {flag} {v}", [*tr, flag, v], [dataset / "arrays.npz"] if dataset else []))
    cases.append(Case("train --resume without a run", [*tr, "--resume"]))
    cases.append(Case("train --data missing", ["train", "--data", "{out}/none", "--out", "{out}/run"]))
    for flag, values in {"--window": ["0", "1", "1e9", "100000"], "--stride": ["0", "-1"], "--min-frames": ["0"],
                         "--workers": ["0", "-1", "100000"], "--seed": ["-1"]}.items():
        for v in values:
            cases.append(Case(f"prepare {flag} {v}", ["prepare", walk, "--out", "{out}/ds", flag, v], [walk]))
    cases.append(Case("prepare missing folder", ["prepare", "{out}/none", "--out", "{out}/ds"]))
    cases.append(Case("prepare into a user folder", ["prepare", walk, "--out", "{out}/mine"], ["{out}/mine/thesis.tex"],
                      setup=lambda out: ((out / "mine").mkdir(), (out / "mine" / "thesis.tex").write_text("mine"))))
    for v in ("0", "-1", "65", "x"):
        cases.append(Case(f"render --panels {v}", ["render", walk, "--out", "{out}/o.png", "--panels", v], [walk]))
    for v in ("x", "0-99999999", "500"):
        cases.append(Case(f"render --highlight {v}", ["render", walk, "--out", "{out}/o.png", "--highlight", v], [walk]))
    for argv in (["frobnicate"], ["inbetween", "--nonsense"], [], ["render", walk], ["convert", walk],
                 ["evaluate", "--data", "{out}/none", "--samples", "0"], ["evaluate", "--data", "{out}/none",
                                                                          "--device", "foo"],
                 ["train-evaluator", "--data", "{out}/none", "--out", "{out}/ev", "--steps", "0"],
                 ["demo", "--seed", "-1"], ["bench", "--checkpoint", "{out}/none"]):
        cases.append(Case(f"usage: {' '.join(map(str, argv))[:40]}", argv, expect="error"))
    cases += _jobs_cases(root, walk)
    cases += _checkpoint_cases(root, walk, dataset)
    cases += _disk_full_cases(walk, tmpfs, dataset)
    # successes that must stay successes
    for name, argv in {"convert": ["convert", walk, "{out}/o.bvh"], "convert glb": ["convert", walk, "{out}/o.glb"],
                       "convert gltf": ["convert", walk, "{out}/o.gltf"],
                       "inbetween": [*ib, *FAST], "inbetween samples": [*ib, "--samples", "3", "--gif", *FAST],
                       "stitch": [*st, *FAST], "render": ["render", walk, "--out", "{out}/o.png"],
                       "info": ["info", walk]}.items():
        cases.append(Case(f"valid: {name}", argv, [walk], expect="ok"))
    return cases


@contextlib.contextmanager
def full_disk(case: Case, out: Path, tmpfs: Path | None):
    """Run the case's outputs onto a full disk: ``out`` is a small tmpfs (as root), else writes fail past 64 KB."""
    if case.setup.startswith("tmpfs"):
        size = case.setup.split(":")[1]
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(out)], check=True)
        try:
            yield
        finally:
            subprocess.run(["umount", "-l", str(out)], check=False)
    else:
        soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
        old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (64_000, hard))
        try:
            yield
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
            signal.signal(signal.SIGXFSZ, old)


def _prepare_case(case: Case, out: Path):
    """A fresh folder for one case, set up; (folder, identity of its inputs, names already in the folder)."""
    out.mkdir(parents=True)
    if callable(case.setup):
        case.setup(out)
    inputs = [Path(str(p).replace("{out}", str(out))) for p in case.inputs]
    return out, _identity(inputs), {p.name for p in out.iterdir()}


def run_matrix(cases: list[Case], root: Path, timeout: float, tmpfs_ok: bool, progress: bool) -> Tally:
    t = Tally()
    for i, case in enumerate(cases):
        out, before, pre = _prepare_case(case, root / "out" / f"{i:04d}")
        ctx = full_disk(case, out, tmpfs_ok) if isinstance(case.setup, str) else contextlib.nullcontext()
        with ctx:
            rc, o, e, crashed, hung, secs = run_inprocess(case, out, timeout)
            kind = account(t, case, out, before, rc, e, crashed, hung, secs, pre)
            if kind == "clean" and isinstance(case.setup, str) and "no space left" not in e:
                t.note(f"full disk reported otherwise: {case.name}: {_error_lines(e)[-1][:200]}")
            if kind == "ok" and isinstance(case.setup, str):
                t.note(f"full disk, yet succeeded: {case.name}")
        if progress and (i + 1) % 50 == 0:
            print(f"  matrix {i + 1}/{len(cases)}: ok {t.ok}, clean {t.clean}, tracebacks {t.tracebacks}, hangs "
                  f"{t.hangs}, clobbered {t.clobbered}, left {t.left}", file=sys.stderr, flush=True)
    return t


def run_subprocess_sample(cases: list[Case], root: Path, timeout: float, n: int, big: dict, seed: int):
    """n cases of the matrix again as processes, plus the large-input cases; (tally, max RSS MB, per-big RSS)."""
    rnd = random.Random(seed)
    eligible = [c for c in cases if c.subprocess_ok and not isinstance(c.setup, str)]
    sample = rnd.sample(eligible, min(n, len(eligible)))
    for name, p in big.items():
        if name.endswith(".bvh"):
            sample += [Case(f"big {name}: info", ["info", p], [p], expect="ok"),
                       Case(f"big {name}: convert bvh", ["convert", p, "{out}/o.bvh"], [p], expect="ok"),
                       Case(f"big {name}: convert glb", ["convert", p, "{out}/o.glb"], [p], expect="ok"),
                       Case(f"big {name}: convert --fps 45", ["convert", p, "{out}/o.bvh", "--fps", "45"], [p],
                            expect="any"),
                       Case(f"big {name}: render png", ["render", p, "--out", "{out}/o.png"], [p], expect="ok"),
                       Case(f"big {name}: inbetween", ["inbetween", "--clip", p, "--keyframes", "0,20", "--out",
                                                       "{out}/o.bvh", *FAST], [p], expect="ok"),
                       Case(f"big {name}: stitch", ["stitch", p, WALK, "--transition", "10", "--out", "{out}/s.bvh",
                                                    *FAST], [p], expect="any")]
        else:
            sample += [Case(f"big {name}: convert bvh", ["convert", p, "{out}/o.bvh"], [p], expect="ok"),
                       Case(f"big {name}: convert glb", ["convert", p, "{out}/o.glb"], [p], expect="ok")]
    t = Tally()
    peak, big_peaks = 0.0, {}
    for i, case in enumerate(sample):
        out, before, pre = _prepare_case(case, root / "sub" / f"{i:04d}")
        rc, o, e, crashed, hung, secs, rss = run_subprocess(case, out, timeout)
        account(t, case, out, before, rc, e, crashed, hung, secs, pre)
        if rss == rss:
            peak = max(peak, rss)
            if case.name.startswith("big"):
                big_peaks[case.name] = (rss, classify(rc, e, crashed, hung), secs)
    return t, peak, big_peaks


# --- fuzz --------------------------------------------------------------------------------------------------

def _bvh_seeds(rnd: random.Random) -> list[bytes]:
    def small(path, frames):
        text = Path(path).read_text(errors="replace")
        head, _, rest = text.partition("MOTION")
        body = [ln for ln in rest.splitlines()[3:] if ln.strip()][:frames]
        return f"{head}MOTION\nFrames: {len(body)}\nFrame Time: 0.0333333\n".encode() + "\n".join(body).encode() + b"\n"

    seeds = [small(REAL[0], 3), small(FIX / "synthetic_root_positions.bvh", 4),
             small(FIX / "synthetic_all_positions.bvh", 3)]
    shared = [p for d in SHARED if d.is_dir() for p in sorted(d.rglob("*.bvh"))]
    for p in rnd.sample(shared, min(12, len(shared))):
        seeds.append(small(p, rnd.randint(1, 6)))
    return seeds


_GARBAGE = [b"abc", b"1e999", b"--1", b"", b"nan", b"NaN", b"-inf", b"0x1F", b"1_0", b"\xc2\xbd", b"\xd9\xa1", b"{",
            b"}", b"\x00", b"\xff\xfe", b"1e-400", b"99999999999999999999", b"1.2.3", b"1e308", b"-1e308", b"JOINT",
            b"End Site", b"MOTION", b"ROOT", b"CHANNELS 999999999", b"Frames: 99999999999", b"Frame Time: 1e-300",
            b"Frame Time: 1e300", b"\r", b"\r\n", b"\t", b"\x0c", b"\u2028".decode("unicode_escape").encode()]


def mutate_bvh(seed: bytes, rnd: random.Random) -> bytes:
    import re

    data = bytearray(seed)
    for _ in range(rnd.randint(1, 4)):
        kind = rnd.choice(["delete_token", "duplicate_line", "garbage", "truncate", "number", "braces", "byte",
                           "header", "append", "block", "bytes"])
        tokens = [m.span() for m in re.finditer(rb"\S+", data)]
        if not data or not tokens:
            data += rnd.choice(_GARBAGE)
            continue
        if kind == "truncate":
            data = data[:rnd.randrange(len(data) + 1)]
        elif kind in ("delete_token", "garbage"):
            a, b = rnd.choice(tokens)
            data[a:b] = b"" if kind == "delete_token" else (rnd.choice(_GARBAGE) if rnd.random() < 0.7 else
                                                           rnd.randbytes(rnd.randint(0, 8)))
        elif kind == "number":
            nums = [m.span() for m in re.finditer(rb"-?[0-9][0-9.e+-]*", data)]
            if nums:
                a, b = rnd.choice(nums)
                data[a:b] = rnd.choice([b"nan", b"inf", b"1e308", b"-0", b"1e-320", b"0", b"3", b"1000000",
                                        str(rnd.uniform(-1e6, 1e6)).encode()])
        elif kind == "duplicate_line":
            lines = bytes(data).split(b"\n")
            i = rnd.randrange(len(lines))
            lines[i:i] = [lines[i]] * rnd.randint(1, 3)
            data = bytearray(b"\n".join(lines))
        elif kind == "braces":
            opens = [i for i, c in enumerate(data) if c == ord("{")]
            closes = [i for i, c in enumerate(data) if c == ord("}")]
            if opens and closes:
                i, k = rnd.choice(opens), rnd.choice(closes)
                data[i], data[k] = data[k], data[i]
        elif kind == "header":
            text = bytes(data)
            repl = rnd.choice([(rb"Frames:\s*\S+", rnd.choice([b"Frames: 0", b"Frames: -1", b"Frames: 1e9",
                                                                 b"Frames: 2", b"Frames: 1000000", b"Frames: 3.5"])),
                               (rb"Frame Time:\s*\S+", rnd.choice([b"Frame Time: 0", b"Frame Time: 1000",
                                                                     b"Frame Time: 1e-300", b"Frame Time: -1",
                                                                     b"Frame Time: 1e-5", b"Frame Time: nan"])),
                               (rb"CHANNELS\s+\d+", rnd.choice([b"CHANNELS 0", b"CHANNELS 7", b"CHANNELS 99999999999"]))])
            data = bytearray(re.sub(repl[0], repl[1], text, count=1))
        elif kind == "append":
            data += rnd.choice([b"\x00" * rnd.randint(1, 100000), b"\n" * rnd.randint(1, 100000),
                                b" 0" * rnd.randint(1, 50000), rnd.randbytes(rnd.randint(1, 1000)), b"\nMOTION\n"])
        elif kind == "block":
            a = rnd.randrange(len(data))
            b = min(len(data), a + rnd.randint(1, 400))
            data[a:a] = data[a:b] * rnd.randint(1, 20)
        elif kind == "bytes":
            a = rnd.randrange(len(data))
            data[a:a + rnd.randint(1, 16)] = rnd.randbytes(rnd.randint(1, 16))
        else:
            data[rnd.randrange(len(data))] = rnd.randrange(256)
    return bytes(data)


def _json_value(rnd: random.Random, depth=0):
    pick = rnd.random()
    if depth > 3 or pick < 0.5:
        return rnd.choice([None, True, False, 0, -1, 1, 2**70, -(2**70), 1.5, float("1e308"), "", "0,20", "0-9,40",
                           "0-99999999", "x", "a.bvh", "out.bvh", "out.gif", "\x00", [0, 20], [1.5], [], [True],
                           list(range(50)), "-5", "5-3", "0" * 100, 10**30, {"a": 1}])
    if pick < 0.75:
        return [_json_value(rnd, depth + 1) for _ in range(rnd.randint(0, 4))]
    return {rnd.choice(["clip", "poses", "keyframes", "at", "out", "length", "seed", "start_frame", "x"]):
            _json_value(rnd, depth + 1) for _ in range(rnd.randint(0, 6))}


def make_job_file(rnd: random.Random, d: Path) -> bytes:
    walk = str(WALK)
    kind = rnd.random()
    if kind < 0.55:
        jobs = []
        for _ in range(rnd.randint(0, 4)):
            job = {"clip": walk, "keyframes": "0,20", "out": str(d / f"o{rnd.randint(0, 3)}.bvh")} \
                if rnd.random() < 0.6 else {"poses": walk, "at": [0], "out": str(d / "p.bvh")}
            for _ in range(rnd.randint(0, 3)):
                key = rnd.choice(["clip", "poses", "keyframes", "at", "out", "length", "seed", "start_frame", "junk"])
                if rnd.random() < 0.2:
                    job.pop(key, None)
                else:
                    job[key] = _json_value(rnd)
            jobs.append(job)
        try:
            return json.dumps(jobs).encode()
        except (ValueError, TypeError):
            return b"[]"
    if kind < 0.8:
        base = bytearray(json.dumps([{"clip": walk, "keyframes": "0,20", "out": str(d / "a.bvh")},
                                     {"poses": walk, "at": [0, 10], "out": str(d / "b.bvh")}]).encode())
        for _ in range(rnd.randint(1, 4)):
            i = rnd.randrange(len(base))
            op = rnd.random()
            if op < 0.4:
                base[i] = rnd.randrange(256)
            elif op < 0.7:
                del base[i:i + rnd.randint(1, 10)]
            else:
                base[i:i] = rnd.choice([b"[", b"{", b"]", b"}", b",", b'"', b"\\", b"1e999", b"null", b"-"])
        return bytes(base)
    if kind < 0.9:
        return rnd.choice([b"[" * rnd.randint(50, 200_000), b"{" * 1000, rnd.randbytes(rnd.randint(0, 5000)),
                           b'["' + b"\\u0000" * 1000 + b'"]', b"[" + b"1," * 100000 + b"1]"])
    return json.dumps(_json_value(rnd)).encode()


def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def make_npz(rnd: random.Random) -> bytes:
    arrays = _amass_arrays(rnd.randint(1, 40), rnd.randrange(1000))
    kind = rnd.random()
    if kind < 0.45:
        for _ in range(rnd.randint(1, 3)):
            key = rnd.choice(list(arrays) + ["mocap_frame_rate", "junk"])
            op = rnd.random()
            if op < 0.2:
                arrays.pop(key, None)
            elif op < 0.4:
                arrays[key] = np.full(rnd.choice([(), (3,), (5, 156), (0, 156), (2, 3), (7, 66), (4, 52, 3)]),
                                      rnd.choice([np.nan, np.inf, 0.0, 1e300, -1.0, 1e6, 120.0]))
            elif op < 0.55:
                arrays[key] = np.array(rnd.choice(["x", b"y", True, [1, 2]]))
            elif op < 0.7:
                arrays[key] = rnd.choice([np.zeros((3, 156), dtype=np.int8), np.zeros((3, 156), np.float16),
                                          np.zeros((3, 156), np.complex64), np.zeros((3, 156), bool)])
            elif op < 0.85 and key in arrays and np.ndim(arrays[key]) > 0:
                a = np.asarray(arrays[key]).copy()
                if a.dtype.kind == "f":
                    a.reshape(-1)[rnd.randrange(a.size)] = rnd.choice([np.nan, np.inf, 1e308, -1e300])
                arrays[key] = a
            else:
                arrays[key] = np.array([None, "z"], dtype=object)
        try:
            buf = io.BytesIO()
            np.savez(buf, **arrays)
            return buf.getvalue()
        except (ValueError, TypeError):
            return _npz_bytes(_amass_arrays(3))
    data = bytearray(_npz_bytes(arrays))
    if kind < 0.8:
        for _ in range(rnd.randint(1, 6)):
            i = rnd.randrange(len(data))
            data[i] = rnd.randrange(256)
    elif kind < 0.9:
        data = data[:rnd.randrange(len(data))]
    else:
        i = rnd.randrange(len(data))
        data[i:i] = rnd.randbytes(rnd.randint(1, 64))
    return bytes(data)


def mutate_checkpoint(base: Path, d: Path, rnd: random.Random) -> bool:
    """A mutated copy of ``base`` in ``d``; returns whether SHA256SUMS was kept."""
    from kinetween.training.checkpoint import write_sums

    shutil.copytree(base, d)
    name = rnd.choice(["config.json", "config.json", "model.safetensors", "train_state.safetensors", "state.json",
                       "SHA256SUMS"])
    f = d / name
    op = rnd.random()
    if name.endswith(".json") and op < 0.5:
        try:
            obj = json.loads(f.read_text())
            path = []
            node = obj
            for _ in range(rnd.randint(1, 5)):
                if isinstance(node, dict) and node:
                    k = rnd.choice(list(node))
                elif isinstance(node, list) and node:
                    k = rnd.randrange(len(node))
                else:
                    break
                path.append((node, k))
                node = node[k]
            if path:
                parent, k = path[-1]
                if rnd.random() < 0.3 and isinstance(parent, dict):
                    del parent[k]
                else:
                    parent[k] = _json_value(rnd)
            f.write_text(json.dumps(obj))
        except (ValueError, TypeError, OverflowError):
            pass
    else:
        data = bytearray(f.read_bytes())
        if not data:
            data = bytearray(b"x")
        if op < 0.8:
            for _ in range(rnd.randint(1, 4)):
                data[rnd.randrange(len(data))] ^= 1 << rnd.randrange(8)
        elif op < 0.9:
            data = data[:rnd.randrange(len(data))]
        else:
            data[:8] = rnd.randbytes(8)
        f.write_bytes(bytes(data))
    keep = rnd.random()
    if keep < 0.4:
        (d / "SHA256SUMS").unlink(missing_ok=True)
        return False
    if keep < 0.6 and name != "SHA256SUMS":  # an edit with the checksums recomputed: only the schema can tell
        write_sums(d, [n for n in ("config.json", "model.safetensors", "train_state.safetensors", "state.json")
                       if (d / n).exists()])
    return True


def fuzz(n: int, root: Path, seed: int, progress: bool) -> dict:
    from kinetween.data.amass import load_amass
    from kinetween.api import read_jobs
    from kinetween.data.bvh import load_bvh, save_bvh
    from kinetween.errors import KinetweenError
    from kinetween.training.checkpoint import load_model, load_train_state

    rnd = random.Random(seed)
    d = root / "fuzz"
    d.mkdir()
    base = tiny_checkpoint(root / "fuzz_ckpt")
    import torch

    from kinetween.config import config_from_json
    from kinetween.model.denoiser import Denoiser
    from kinetween.training.checkpoint import read_config

    cfg = config_from_json(read_config(base)["config"])
    seeds = _bvh_seeds(rnd)
    shares = {"bvh": int(n * 0.4), "npz": int(n * 0.2), "jobs": int(n * 0.2)}
    shares["checkpoint"] = n - sum(shares.values())
    results = {}
    for kind, count in shares.items():
        r = {"files": 0, "valid": 0, "clean": 0, "tracebacks": 0, "hangs": 0, "notes": [], "max_s": 0.0}
        for i in range(count):
            r["files"] += 1
            t0 = time.perf_counter()
            try:
                with alarm(5.0), warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    if kind == "bvh":
                        p = d / f"f{i}.bvh"
                        p.write_bytes(mutate_bvh(rnd.choice(seeds), rnd))
                        try:
                            m = load_bvh(p)
                            assert np.isfinite(m.local_rotations).all() and np.isfinite(m.local_positions).all()
                            save_bvh(m, d / "rt.bvh")
                            back = load_bvh(d / "rt.bvh")
                            assert back.num_frames == m.num_frames and back.skeleton.names == m.skeleton.names
                            r["valid"] += 1
                        finally:
                            p.unlink(missing_ok=True)
                    elif kind == "npz":
                        p = d / f"f{i}.npz"
                        p.write_bytes(make_npz(rnd))
                        try:
                            m = load_amass(p)
                            assert np.isfinite(m.local_rotations).all() and np.isfinite(m.local_positions).all()
                            r["valid"] += 1
                        finally:
                            p.unlink(missing_ok=True)
                    elif kind == "jobs":
                        p = d / f"f{i}.json"
                        p.write_bytes(make_job_file(rnd, d))
                        try:
                            jobs = read_jobs(p)
                            assert isinstance(jobs, list) and jobs
                            r["valid"] += 1
                        finally:
                            p.unlink(missing_ok=True)
                    else:
                        c = d / f"c{i}"
                        try:
                            mutate_checkpoint(base, c, rnd)
                            load_model(c)
                            model = Denoiser(cfg.model)
                            opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
                            load_train_state(c, model, opt)
                            r["valid"] += 1
                        finally:
                            shutil.rmtree(c, ignore_errors=True)
            except Hang:
                r["hangs"] += 1
                r["notes"].append(f"hang #{i}")
            except KinetweenError:
                r["clean"] += 1
            except BaseException as err:  # noqa: BLE001
                r["tracebacks"] += 1
                if len(r["notes"]) < 10:
                    r["notes"].append(f"#{i}: {type(err).__name__}: {str(err)[:200]}")
            r["max_s"] = max(r["max_s"], time.perf_counter() - t0)
            if progress and (i + 1) % 1000 == 0:
                print(f"  fuzz {kind} {i + 1}/{count}: valid {r['valid']}, clean {r['clean']}, tracebacks "
                      f"{r['tracebacks']}, hangs {r['hangs']}", file=sys.stderr, flush=True)
        results[kind] = r
    return results


# --- main --------------------------------------------------------------------------------------------------

def _can_mount(root: Path) -> bool:
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    probe = root / "mount_probe"
    probe.mkdir()
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(probe)], capture_output=True).returncode == 0
    if ok:
        subprocess.run(["umount", str(probe)], check=False)
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fuzz", type=int, default=10_000, help="fuzz files, over all loaders")
    ap.add_argument("--subprocess", type=int, default=40, help="matrix cases run again as processes")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds before a run counts as a hang")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="a few cases of each part (to try the script)")
    ap.add_argument("--no-big", action="store_true", help="skip the 95 MB inputs")
    ap.add_argument("--json", help="also write the figures here")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    t_start = time.time()
    root = Path(tempfile.mkdtemp(prefix="kinetween-robustness-"))
    try:
        print(f"building inputs in {root} ...", file=sys.stderr, flush=True)
        inputs = build_inputs(root)
        if args.no_big or args.quick:
            for p in inputs["big"].values():
                p.unlink()
            inputs["big"] = {}
        from kinetween.data.prepare import prepare

        dataset = root / "dataset"
        prepare(REAL, dataset, workers=1, progress=False, window=30)
        mountable = _can_mount(root)
        cases = build_matrix(root, inputs, dataset, mountable)
        rnd = random.Random(args.seed)
        if args.quick:
            cases = rnd.sample(cases, 40)
        print(f"matrix: {len(cases)} cases (full disk: {'a 64 KB / 1 MB tmpfs' if mountable else 'file size limit'})",
              file=sys.stderr, flush=True)
        t0 = time.time()
        mt = run_matrix(cases, root, args.timeout, mountable, progress=True)
        matrix_s = time.time() - t0
        rss_matrix = rss_mb()
        t0 = time.time()
        st, sub_peak, big_peaks = run_subprocess_sample(cases, root, max(args.timeout, 120.0),
                                                        4 if args.quick else args.subprocess, inputs["big"], args.seed)
        sub_s = time.time() - t0
        t0 = time.time()
        fz = fuzz(100 if args.quick else args.fuzz, root, args.seed, progress=True)
        fuzz_s = time.time() - t0
        rss_all = rss_mb()
    finally:
        if not args.keep:
            for p in sorted(root.glob("out/*")):
                if os.path.ismount(p):
                    subprocess.run(["umount", "-l", str(p)], check=False)
            shutil.rmtree(root, ignore_errors=True)

    total = mt.runs + st.runs
    print(f"\nCLI matrix: {total} invocations ({mt.runs} in-process in {matrix_s:.0f} s, {st.runs} as subprocesses in "
          f"{sub_s:.0f} s)")
    for label, t in (("in-process", mt), ("subprocess", st)):
        print(f"  {label:<11} succeeded {t.ok:>4} | clean errors {t.clean:>4} | unclean errors {t.unclean} | "
              f"tracebacks {t.tracebacks} | hangs {t.hangs} | files clobbered {t.clobbered} | outputs left after an "
              f"error {t.left} | slowest {t.slowest[0]:.1f} s ({t.slowest[1]})")
    print(f"  peak memory: in-process {rss_matrix:.0f} MB (whole matrix, one process); subprocesses max "
          f"{sub_peak:.0f} MB")
    for name, (rss, kind, secs) in sorted(big_peaks.items()):
        print(f"    {name}: {rss:.0f} MB peak RSS, {kind}, {secs:.1f} s")
    print(f"Fuzz: {sum(r['files'] for r in fz.values())} files in {fuzz_s:.0f} s")
    for kind, r in fz.items():
        print(f"  {kind:<10} {r['files']:>5} files | valid {r['valid']:>5} | clean errors {r['clean']:>5} | "
              f"tracebacks {r['tracebacks']} | hangs {r['hangs']} | slowest {r['max_s']:.2f} s")
    print(f"  peak memory (this process, matrix + fuzz): {rss_all:.0f} MB")
    notes = mt.notes + st.notes + [n for r in fz.values() for n in r["notes"]]
    if notes:
        print("notes:")
        for n in notes[:60]:
            print("  " + n)
    bad = (mt.tracebacks + st.tracebacks + mt.hangs + st.hangs + mt.clobbered + st.clobbered + mt.left + st.left
           + mt.unclean + st.unclean + sum(r["tracebacks"] + r["hangs"] for r in fz.values()))
    mem_ok = sub_peak < 1024 and all(rss < 1024 for rss, _, _ in big_peaks.values())
    print(f"total {time.time() - t_start:.0f} s; {'PASS' if bad == 0 and mem_ok else 'FAIL'}")
    if args.json:
        Path(args.json).write_text(json.dumps({"matrix": vars(mt), "subprocess": vars(st), "fuzz": fz,
                                               "rss_matrix_mb": rss_matrix, "rss_subprocess_mb": sub_peak,
                                               "big": big_peaks, "rss_all_mb": rss_all}, indent=1, default=str))
    return 0 if bad == 0 and mem_ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
