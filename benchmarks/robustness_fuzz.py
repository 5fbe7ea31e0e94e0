"""The fuzz of benchmarks/robustness.py: seeded mutations of valid BVH files, AMASS .npz files, job lists and
checkpoints, each read by its loader under a 5 s alarm and counted as valid, a clean error or a traceback."""

from __future__ import annotations

import io
import json
import random
import shutil
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from robustness_common import FIX, REAL, SHARED, WALK, Hang, alarm
from robustness_faults import tiny_checkpoint
from robustness_inputs import amass_arrays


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
    arrays = amass_arrays(rnd.randint(1, 40), rnd.randrange(1000))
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
            return _npz_bytes(amass_arrays(3))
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
    from kinetween.training.checksums import write_sums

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
