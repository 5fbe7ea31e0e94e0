"""Faults for benchmarks/robustness.py's matrix: corrupt checkpoints (flipped bits, truncated weights, edited or
non-UTF-8 JSON, a missing file; with and without SHA256SUMS) for sampling and for ``train --resume``, and outputs
written onto a full disk."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from robustness_common import FAST, REAL, SHIPPED, Case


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


def checkpoint_cases(root: Path, walk: Path, dataset: Path | None) -> list[Case]:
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


def disk_full_cases(walk: Path, tmpfs: Path | None, dataset: Path | None) -> list[Case]:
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
