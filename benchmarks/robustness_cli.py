"""The CLI matrix of benchmarks/robustness.py: every malformed input through every command that reads it, bad
values for every numeric and path argument, usage errors, ``--jobs`` files, the faults (robustness_faults.py) and
the successes that must stay successes."""

from __future__ import annotations

import json
import random
import shutil
from pathlib import Path


from robustness_common import FAST, GB, RUNCLIP, Case
from robustness_faults import checkpoint_cases, disk_full_cases


def jobs_cases(root: Path, walk: Path) -> list[Case]:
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
    cases += jobs_cases(root, walk)
    cases += checkpoint_cases(root, walk, dataset)
    cases += disk_full_cases(walk, tmpfs, dataset)
    # successes that must stay successes
    for name, argv in {"convert": ["convert", walk, "{out}/o.bvh"], "convert glb": ["convert", walk, "{out}/o.glb"],
                       "convert gltf": ["convert", walk, "{out}/o.gltf"],
                       "inbetween": [*ib, *FAST], "inbetween samples": [*ib, "--samples", "3", "--gif", *FAST],
                       "stitch": [*st, *FAST], "render": ["render", walk, "--out", "{out}/o.png"],
                       "info": ["info", walk]}.items():
        cases.append(Case(f"valid: {name}", argv, [walk], expect="ok"))
    return cases
