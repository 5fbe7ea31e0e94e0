"""Why the model is level with interpolation on cmu_131 while it beats it 3x on Bandai walks: the other_rigs
windows scored on the body, where the error goes, and how much starting and stopping each data set holds.

    PYTHONPATH=src python benchmarks/cmu_walk_windows.py --part body [--shift]   # cmu_131 and Bandai walks on the body
    PYTHONPATH=src python benchmarks/cmu_walk_windows.py --part groups           # error by joint group, gap 15
    PYTHONPATH=src python benchmarks/cmu_walk_windows.py --part transitions      # starts and stops in the data

``body``: each cmu_131 clip retargeted onto the body at its own 120 fps (``rig_context(...).to_body``), then the
``benchmarks/other_rigs.py`` windows (16 per gap, 10 past keys, gap 5 / 15 / 30, the target) in-betweened on the
body (no retargeting in the call), model vs interpolation on the body's joints, split by the window's net root speed
(over 0.5 leg lengths per second: "moving"); the same for four Bandai walk clips (``walk_normal``, ``walk_tired``,
``walk-left_happy``, ``walk_old``, take 001). ``--shift``: every non-root joint's local rotations turned by the
difference of the two sets' mean rotations (Bandai walks given cmu_131's mean pose, cmu_131 given Bandai's).
``groups``: the moving windows at gap 15, mean joint error (cm) by group and by gap frame. ``transitions``: the
share of 2-s windows (every 5th frame at 15 fps) whose root speed (0.5-s means) goes from under 0.2 to over 0.6 leg
lengths per second or back, in the prepared Bandai dataset (phase 0 sequences, by content) and in cmu_131.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from kinetween import api
from kinetween.data.bvh import load_bvh
from kinetween.data.dataset import load_dataset
from kinetween.data.kinematics import global_positions
from kinetween.data.motion import Motion
from kinetween.data.rotations import quat_inverse, quat_multiply
from kinetween.sampling.on_rig import rig_context

sys.path.insert(0, str(Path(__file__).resolve().parent))
from other_rigs import GAPS, PAST, score, windows

LEG = 80.1  # the body's leg length (cm)
BANDAI_WALKS = ("walk_normal", "walk_tired", "walk-left_happy", "walk_old")


def bodies_of(model, data: Path):
    bandai = data / "bandai_namco" / "dataset" / "Bandai-Namco-Research-Motiondataset-1" / "data"
    walks = [load_bvh(bandai / f"dataset-1_{n}_001.bvh") for n in BANDAI_WALKS]
    cmu = []
    for f in sorted((data / "cmu_131").glob("*.bvh")):
        c = load_bvh(f)
        cmu.append(rig_context(model, c, floor_from=c.resample(model.fps)).to_body(c))
    return {"bandai walks": walks, "cmu_131": cmu}


def mean_quat(q: np.ndarray) -> np.ndarray:
    q = q.reshape(-1, 4)
    q = q * np.sign(q @ q[0] + 1e-12)[:, None]
    m = q.mean(0)
    return m / np.linalg.norm(m)


def shifted(motions, mine, theirs, joints):
    """``motions`` with each joint's local rotations turned (on the right) from the mean of ``mine`` to that of
    ``theirs``."""
    out = []
    for m in motions:
        rot = m.local_rotations.copy()
        for j in joints:
            d = quat_multiply(quat_inverse(mean_quat(np.concatenate([x.local_rotations[:, j] for x in mine]))),
                              mean_quat(np.concatenate([x.local_rotations[:, j] for x in theirs])))
            rot[:, j] = quat_multiply(rot[:, j], np.broadcast_to(d, rot[:, j].shape))
        out.append(Motion(m.skeleton, m.fps, rot, m.local_positions))
    return out


def net_speed(motion: Motion, start: int, gap: int, fps: float) -> float:
    w = global_positions(motion.slice(start).resample(fps).slice(0, PAST + gap + 1))[:, 1]
    return float(np.linalg.norm(w[-1, [0, 2]] - w[0, [0, 2]]) / (len(w) / fps) / LEG)


def part_body(model, sets, shift: bool):
    if shift:
        joints = list(range(2, model.skeleton.num_joints))  # every joint below the hips
        a, b = sets["bandai walks"], sets["cmu_131"]
        sets = {"bandai walks, cmu_131's mean pose": shifted(a, a, b, joints),
                "cmu_131, Bandai walks' mean pose": shifted(b, b, a, joints)}
    for name, bodies in sets.items():
        for gap in GAPS:
            rows = []
            for i, start in windows(bodies, model.fps, gap, 16):
                e = [score(model, bodies[i], start, gap, m)[0] for m in ("model", "interpolation")]
                rows.append((net_speed(bodies[i], start, gap, model.fps), *e))
            rows = np.array(rows)
            msg = f"{name} gap {gap}: all {rows[:, 1].mean() / rows[:, 2].mean():.2f}x"
            for label, sel in (("moving", rows[:, 0] > 0.5), ("slow", rows[:, 0] <= 0.5)):
                if sel.any():
                    msg += f" | {label} n={sel.sum()}: {rows[sel, 1].mean() / rows[sel, 2].mean():.2f}x"
            print(msg, flush=True)


def part_groups(model, sets, gap: int = 15):
    names = list(model.skeleton.names)
    groups = {"hips": ["Hips"], "spine/head": ["Spine", "Chest", "Neck", "Head"],
              "arms": [n for n in names if "Arm" in n or "Hand" in n or "Shoulder" in n],
              "legs": [n for n in names if "Leg" in n], "feet": [n for n in names if "Foot" in n or "Toes" in n]}
    keys = list(range(PAST)) + [PAST + gap]
    for name, bodies in sets.items():
        acc = {m: {g: [] for g in groups} for m in ("model", "interpolation")}
        prof = {m: [] for m in acc}
        for i, start in windows(bodies, model.fps, gap, 16):
            if net_speed(bodies[i], start, gap, model.fps) <= 0.5:
                continue
            truth = global_positions(bodies[i].slice(start).resample(model.fps).slice(0, PAST + gap + 1))
            for m in acc:
                [out] = api.inbetween_clip(model, bodies[i], keys, start_frame=start, method=m, seed=0)
                e = np.linalg.norm(global_positions(out)[PAST:PAST + gap] - truth[PAST:PAST + gap], axis=-1)
                for g, js in groups.items():
                    acc[m][g].append(e[:, [names.index(n) for n in js]].mean())
                prof[m].append(e[:, 1:].mean(axis=1))
        print(f"{name}: {len(prof['model'])} moving windows, gap {gap}, mean joint error (cm) model / interpolation")
        for g in groups:
            print(f"  {g:<11} {np.mean(acc['model'][g]):6.2f} / {np.mean(acc['interpolation'][g]):6.2f}")
        for m, rows in prof.items():
            print(f"  by gap frame, {m:<13}", " ".join(f"{x:.1f}" for x in np.mean(rows, axis=0)))


def starts_and_stops(xz: np.ndarray, fps: float = 15.0):
    v = np.r_[0.0, np.linalg.norm(np.diff(xz, axis=0), axis=1) * fps] / LEG
    k = round(fps / 2)
    vs = np.convolve(v, np.ones(k) / k, mode="same")
    n = hit = 0
    for s in range(0, len(vs) - 2 * int(fps), 5):
        w = vs[s:s + 2 * int(fps)]
        n += 1
        hit += bool(w.min() < 0.2 and w.max() > 0.6)
    return n, hit, float((vs > 0.6).mean())


def part_transitions(model, data: Path, dataset: Path):
    ds = load_dataset(dataset, verify=False)
    off, F, clips = ds.arrays["sequence_offsets"], ds.arrays["features"], ds.meta["clips"]
    total, by = [0, 0], {}
    for s in range(len(off) - 1):
        if ds.arrays["sequence_phase"][s] != 0:
            continue
        n, h, _ = starts_and_stops(F[off[s]:off[s + 1], [0, 2]].astype(np.float64), ds.fps)
        content = Path(clips[int(ds.arrays["sequence_clip"][s])]["path"]).stem.split("_")[1]
        a = by.setdefault(content, [0, 0])
        a[0] += n
        a[1] += h
        total[0] += n
        total[1] += h
    print(f"{dataset.name}: {total[1]} of {total[0]} 2-s windows start or stop ({100 * total[1] / total[0]:.1f}%); "
          "by content: " + ", ".join(f"{k} {v[1]}/{v[0]}" for k, v in sorted(by.items()) if v[1]))
    for f in sorted((data / "cmu_131").glob("*.bvh")):
        c = load_bvh(f)
        b = rig_context(model, c, floor_from=c.resample(model.fps)).to_body(c.resample(model.fps))
        n, h, fast = starts_and_stops(global_positions(b)[:, 1][:, [0, 2]], model.fps)
        print(f"{f.name}: {h} of {n} 2-s windows start or stop ({100 * h / n:.0f}%); faster than 0.6 legs/s in "
              f"{100 * fast:.0f}% of its frames")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    here = Path(__file__).resolve().parents[1]
    shared = next((d / "shared" / "data" for d in here.parents if (d / "shared" / "data").is_dir()), None)
    ap.add_argument("--part", choices=("body", "groups", "transitions"), required=True)
    ap.add_argument("--shift", action="store_true", help="body: swap the two sets' mean poses")
    ap.add_argument("--data", type=Path, default=shared)
    ap.add_argument("--dataset", type=Path, default=here / "datasets" / "bandai15_all",
                    help="transitions: a prepared Bandai dataset (default datasets/bandai15_all)")
    args = ap.parse_args()
    model = api.load_model()
    if args.part == "transitions":
        part_transitions(model, args.data, args.dataset)
    elif args.part == "body":
        part_body(model, bodies_of(model, args.data), args.shift)
    else:
        part_groups(model, bodies_of(model, args.data))


if __name__ == "__main__":
    main()
