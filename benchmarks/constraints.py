"""Constraints beyond whole key poses, measured: partial-body keys, a root path and ``--fix-feet``.

    python benchmarks/constraints.py --data datasets/bandai15 --split test --out docs/results/constraints.json

Windows: 41-frame pieces (every 20 frames) of the split's windows, the LaFAN1 transition task of 30 frames —
whole key poses on frames 0-9 and 40 — and, per constraint kind, on top of it: a key on some joints only at frame
25 (or at 15, 20, ..., 35), the root's ground path (x, z [and facing]) of the truth on frames 10-39, or foot
locking. Every constraint value comes from the truth. Every kind goes through ``sampling.inbetween.inbetween``,
the call behind ``kinetween inbetween`` (shipped model, default sampler), with the same seed per window.

Per kind, over the 30 transition frames:
- ``constrained_error_cm``: the largest error on what was constrained — for joint keys the constrained part of
  the pose (``constraints.constrained_joint_error``: zero exactly when every keyed joint's rotation, and the
  root's position, are the key's), ``world_error_cm`` on keyed joints whose whole chain to the root is keyed;
  for a path the root's ground position and the facing (degrees);
- ``l2p_free``: LaFAN1 L2P (z-scored with the training split's position statistics, canonical at the last
  context frame) on the free joints — those no constraint of the kind touches — for the model and for
  ``interpolation`` of the free joints (the same constraints, every dimension interpolated through the frames
  where it is known: ``--method interpolation``); ``l2p_all`` on every moving joint;
- ``foot_skating``: ``metrics.foot_skating_ratio`` of the feet on the transition (and its ends), next to the
  truth's.
The model is the mean over ``--samples`` samples per window.

``--contact-sweep`` (on ``--split val``) instead tabulates ``--fix-feet``'s contact thresholds against foot
skating and L2P, the measurement its defaults come from:

    python benchmarks/constraints.py --split val --contact-sweep --samples 2 --out docs/results/constraints_contacts_val.json
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from kinetween.api import load_model
from kinetween.data.dataset import iterate_windows, load_dataset
from kinetween.data.features import body_subtree, canonical_frame, canonicalize_window, features_to_motion
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion
from kinetween.evaluation import metrics as M
from kinetween.evaluation.canonical import position_stats
from kinetween.fileio import write_text_atomic
from kinetween.sampling.constraints import (RootPath, constrained_joint_error, feature_joint_mask, key_feature_mask,
                                            path_from_motion)
from kinetween.sampling.inbetween import SampleConfig, inbetween

CONTEXT, GAP = 10, 30
LENGTH = CONTEXT + GAP + 1
WHOLE_KEYS = list(range(CONTEXT)) + [LENGTH - 1]
TRANSITION = slice(CONTEXT, CONTEXT + GAP)
MID = CONTEXT + GAP // 2
EVERY5 = list(range(15, 40, 5))

# name -> (joint keys {frame: groups}, path: None | "ground" | "facing", fix_feet)
KINDS = {
    "whole poses only": ({}, None, False),
    "legs,root @25": ({MID: "legs,root"}, None, False),
    "legs,root @15,20,..,35": ({f: "legs,root" for f in EVERY5}, None, False),
    "arms @25": ({MID: "arms"}, None, False),
    "upper-body @25": ({MID: "upper-body"}, None, False),
    "root @25": ({MID: "root"}, None, False),
    "path (x, z) 10-39": ({}, "ground", False),
    "path + facing 10-39": ({}, "facing", False),
    "--fix-feet": ({}, None, True),
    "path + facing + --fix-feet": ({}, "facing", True),
}


def test_windows(ds, split: str, limit: int | None):
    """(N, LENGTH, F) canonical pieces of the split's windows, every 20 frames, evenly thinned to ``limit``."""
    pieces = []
    for b in iterate_windows(ds, split, batch_size=64):
        for i, n in enumerate(b.lengths.tolist()):
            for s in range(0, n - LENGTH + 1, 20):
                pieces.append(canonicalize_window(b.features[i, s:s + LENGTH].double(), b.yaw[i, s:s + LENGTH].double(),
                                                  0).float())
    if limit is not None and len(pieces) > limit:
        pieces = [pieces[int(k)] for k in np.linspace(0, len(pieces) - 1, limit).round()]
    return torch.stack(pieces)


def lafan_positions(motion: Motion, frame) -> np.ndarray:
    """(T, J, 3) global positions in ``frame`` (the truth's canonical frame at the last context frame)."""
    _, g = forward_kinematics(motion.local_rotations, motion.local_positions, motion.skeleton.parents)
    c, s = math.cos(-frame.yaw), math.sin(-frame.yaw)
    d = g - np.asarray(frame.origin)
    return np.stack([c * d[..., 0] + s * d[..., 2], d[..., 1], c * d[..., 2] - s * d[..., 0]], axis=-1)


def world_anchored(jm: np.ndarray, parents, traj: int) -> np.ndarray:
    """(J,) keyed joints whose every ancestor down to the trajectory joint is keyed too."""
    out = np.zeros_like(jm)
    for j in range(len(parents)):
        out[j] = jm[j] and (j == traj or (parents[j] >= 0 and out[parents[j]]))
    return out


def run(args) -> dict:
    torch.set_num_threads(args.threads)
    t0 = time.time()
    model = load_model(args.checkpoint)
    ds = load_dataset(args.data)
    windows = test_windows(ds, args.split, args.windows)
    sk, layout = model.skeleton, model.layout
    mean, std = position_stats(ds, "train", CONTEXT - 1, 256)
    moving = np.zeros(sk.num_joints, dtype=bool)
    moving[body_subtree(sk.parents, layout.trajectory_joint)] = True
    feet = M.foot_joints(sk.names)
    cfg = SampleConfig()
    truths = [features_to_motion(w.numpy(), layout, sk, model.fps) for w in windows]
    frames = [canonical_frame(t, layout, CONTEXT - 1) for t in truths]
    real_pos = np.stack([lafan_positions(t, f) for t, f in zip(truths, frames)])
    skate_span = slice(CONTEXT - 1, LENGTH)
    result = {"command": "python benchmarks/constraints.py " + " ".join(args.argv), "split": args.split,
              "windows": len(windows), "samples": args.samples, "sampler": f"{cfg.sampler} {cfg.num_inference_steps}",
              "checkpoint": args.checkpoint or "shipped", "task": "keys 0-9 and 40 (whole poses), transition 10-39",
              "real_foot_skating": M.foot_skating_ratio(real_pos[:, skate_span][:, :, feet], model.fps),
              "kinds": {}}
    for name, (joints, path_kind, fix) in KINDS.items():
        if args.kinds and name not in args.kinds:
            continue
        at = sorted(set(WHOLE_KEYS) | set(joints))
        dims = key_feature_mask(sk, layout, at, joints)
        partial = [i for i in range(len(at)) if not dims[i].all()]
        pj = feature_joint_mask(dims[partial], sk, layout) if partial else np.zeros((0, sk.num_joints), dtype=bool)
        free = moving.copy()
        free[pj.any(axis=0)] = False
        if path_kind is not None:
            free[layout.trajectory_joint] = False
        anchored = world_anchored(pj.any(axis=0), sk.parents, layout.trajectory_joint)
        row = {"constrained_error_cm": 0.0 if partial else None, "world_error_cm": 0.0 if anchored.any() else None,
               "path_error_cm": 0.0 if path_kind else None, "facing_error_deg": 0.0 if path_kind == "facing" else None,
               "free_joints": [sk.names[j] for j in np.flatnonzero(free)]}
        preds = {"model": [], "interpolation": []}
        for w, (truth, frame) in enumerate(zip(truths, frames)):
            poses = Motion(sk, model.fps, truth.local_rotations[at], truth.local_positions[at])
            path = None
            if path_kind is not None:
                full = path_from_motion(truth, layout, model.fps, facing=path_kind == "facing")
                keep = np.arange(CONTEXT, CONTEXT + GAP)
                path = RootPath(keep, full.xz[keep], None if full.yaw is None else full.yaw[keep])
            kw = dict(joints=joints or None, path=path, config=cfg)
            outs = inbetween(model, poses, at, length=LENGTH, num_samples=args.samples, seed=args.seed + w,
                             fix_feet=fix, **kw)
            [interp] = inbetween(model, poses, at, length=LENGTH, method="interpolation", **kw)
            preds["model"].append(np.stack([lafan_positions(o, frame) for o in outs]))
            preds["interpolation"].append(lafan_positions(interp, frame)[None])
            for o in outs:
                if partial:
                    f_at = [at[i] for i in partial]
                    row["constrained_error_cm"] = max(row["constrained_error_cm"],
                                                      constrained_joint_error(o, truth, f_at, pj))
                    if anchored.any():
                        _, g = forward_kinematics(o.local_rotations[f_at], o.local_positions[f_at], sk.parents)
                        _, gt = forward_kinematics(truth.local_rotations[f_at], truth.local_positions[f_at], sk.parents)
                        err = np.linalg.norm(g - gt, axis=-1)[:, anchored]
                        row["world_error_cm"] = max(row["world_error_cm"], float(err.max()))
                if path is not None:
                    r, g = forward_kinematics(o.local_rotations, o.local_positions, sk.parents)
                    xz = g[path.frames, layout.trajectory_joint][:, [0, 2]]
                    row["path_error_cm"] = max(row["path_error_cm"], float(np.linalg.norm(xz - path.xz, axis=1).max()))
                    if path.yaw is not None:
                        from kinetween.data.features import facing_yaw

                        yaw = facing_yaw(g, r[:, layout.trajectory_joint], layout)[path.frames]
                        d = np.degrees(np.abs((yaw - path.yaw + np.pi) % (2 * np.pi) - np.pi)).max()
                        row["facing_error_deg"] = max(row["facing_error_deg"], float(d))
        for method, p in preds.items():
            p = np.stack(p, axis=1)  # (S, N, T, J, 3)
            fj, mj = np.flatnonzero(free), np.flatnonzero(moving)
            l2p_free = [M.l2p(s[:, TRANSITION][:, :, fj], real_pos[:, TRANSITION][:, :, fj], mean[fj], std[fj]) for s in p]
            l2p_all = [M.l2p(s[:, TRANSITION][:, :, mj], real_pos[:, TRANSITION][:, :, mj], mean[mj], std[mj]) for s in p]
            skate = [M.foot_skating_ratio(s[:, skate_span][:, :, feet], model.fps) for s in p]
            row[method] = {"l2p_free": float(np.mean(l2p_free)), "l2p_all": float(np.mean(l2p_all)),
                           "foot_skating": float(np.mean(skate))}
        row["l2p_free_ratio"] = row["model"]["l2p_free"] / row["interpolation"]["l2p_free"]
        result["kinds"][name] = row
        print(f"{name}: done ({time.time() - t0:.0f} s)", flush=True)
    result["seconds"] = round(time.time() - t0, 1)
    return result


def contact_sweep(args) -> dict:
    """How ``--fix-feet``'s contact thresholds trade skating for L2P: the whole-pose task's model outputs (on
    ``--split``, normally val, where the defaults were chosen) locked with each (height, speed, blend)."""
    import itertools

    from kinetween.sampling.feet import fix_feet

    torch.set_num_threads(args.threads)
    model = load_model(args.checkpoint)
    ds = load_dataset(args.data)
    windows = test_windows(ds, args.split, args.windows)
    sk, layout = model.skeleton, model.layout
    mean, std = position_stats(ds, "train", CONTEXT - 1, 256)
    mj, feet = body_subtree(sk.parents, layout.trajectory_joint), M.foot_joints(sk.names)
    truths = [features_to_motion(w.numpy(), layout, sk, model.fps) for w in windows]
    frames = [canonical_frame(t, layout, CONTEXT - 1) for t in truths]
    real = np.stack([lafan_positions(t, f) for t, f in zip(truths, frames)])
    outs = [inbetween(model, Motion(sk, model.fps, t.local_rotations[WHOLE_KEYS], t.local_positions[WHOLE_KEYS]),
                      WHOLE_KEYS, length=LENGTH, num_samples=args.samples, seed=args.seed + w)
            for w, t in enumerate(truths)]
    keys = np.isin(np.arange(LENGTH), WHOLE_KEYS)

    def score(motions):
        p = np.stack([np.stack([lafan_positions(o, f) for o in ms]) for ms, f in zip(motions, frames)], axis=1)
        return {"l2p_all": float(np.mean([M.l2p(x[:, TRANSITION][:, :, mj], real[:, TRANSITION][:, :, mj], mean[mj],
                                                std[mj]) for x in p])),
                "foot_skating": float(np.mean([M.foot_skating_ratio(x[:, CONTEXT - 1:][:, :, feet], model.fps)
                                              for x in p]))}

    rows = [{"setting": "no --fix-feet", **score(outs)}]
    for h, v, b in itertools.product((5.0, 6.0, 8.0), (0.5, 1.0, 1.5, 2.0), (2, 3, 5)):
        fixed = [[fix_feet(o, layout, keys, height_cm=h, speed_mps=v, blend=b) for o in ms] for ms in outs]
        rows.append({"height_cm": h, "speed_mps": v, "blend": b, **score(fixed)})
    base = rows[0]["l2p_all"]
    print("| height (cm) | speed (m/s) | blend (frames) | foot skating | L2P all | L2P change |\n|---|---|---|---|---|---|")
    print(f"| — | — | — | {rows[0]['foot_skating']:.3f} | {base:.3f} | — |")
    for r in rows[1:]:
        print(f"| {r['height_cm']:g} | {r['speed_mps']:g} | {r['blend']} | {r['foot_skating']:.3f} | {r['l2p_all']:.3f} | "
              f"{100 * (r['l2p_all'] / base - 1):+.1f}% |")
    return {"command": "python benchmarks/constraints.py " + " ".join(args.argv), "split": args.split,
            "windows": len(windows), "samples": args.samples, "real_foot_skating":
            M.foot_skating_ratio(real[:, CONTEXT - 1:][:, :, feet], model.fps), "rows": rows}


def table(result: dict) -> str:
    def f(v, fmt):
        return "—" if v is None else format(v, fmt)

    lines = ["| constraint | constrained error (cm) | world / path error (cm) | facing error (°) | L2P free: model | "
             "L2P free: interpolation | ratio | L2P all: model | foot skating: model | interpolation |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in result["kinds"].items():
        world = r["world_error_cm"] if r["world_error_cm"] is not None else r["path_error_cm"]
        lines.append(f"| {name} | {f(r['constrained_error_cm'], '.1e')} "
                     f"| {f(world, '.1e')} | {f(r['facing_error_deg'], '.1e')} | {r['model']['l2p_free']:.3f} | "
                     f"{r['interpolation']['l2p_free']:.3f} | {r['l2p_free_ratio']:.2f} | {r['model']['l2p_all']:.3f} | "
                     f"{r['model']['foot_skating']:.3f} | {r['interpolation']['foot_skating']:.3f} |")
    lines.append(f"\nreal motion's foot skating on the same frames: {result['real_foot_skating']:.3f}; "
                 f"{result['windows']} {result['split']} windows, {result['samples']} samples each, "
                 f"{result['seconds']:.0f} s")
    return "\n".join(lines)


def main(argv=None) -> None:
    import sys

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", default="datasets/bandai15", help="a prepared dataset")
    p.add_argument("--split", default="test", choices=["test", "val"])
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the shipped model)")
    p.add_argument("--windows", type=int, default=128, help="at most this many windows (evenly spread)")
    p.add_argument("--samples", type=int, default=3, help="model samples per window")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--kinds", nargs="*", default=None, help=f"only these kinds (of: {', '.join(KINDS)})")
    p.add_argument("--contact-sweep", action="store_true",
                   help="instead: --fix-feet's contact thresholds against skating and L2P (use --split val)")
    p.add_argument("--out", default=None, help="write the figures to this JSON file")
    args = p.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if args.contact_sweep:
        result = contact_sweep(args)
    else:
        result = run(args)
        print(table(result))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(args.out, json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
