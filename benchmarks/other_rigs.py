"""In-betweening on rigs other than the training skeleton, through the public API the CLI uses (same defaults).

    PYTHONPATH=src python benchmarks/other_rigs.py [--windows 8] [--data ../shared/data] [--split held-out]

For each of cmu_salsa/ (43 joints, metres, 120 fps), cmu_131/ (31 CMU joints, CMU units, 120 fps) and reactidle/
(19 Blender joints, metres, 24 fps): LaFAN1-style windows at the model's 15 fps (10 past key frames, a gap of
5 / 15 / 30 frames, the target frame), windows spread evenly over the rig's clips. Each window is in-betweened
by ``api.inbetween_clip`` (what ``kinetween inbetween --clip C --keyframes 0-9,T`` runs: key poses retargeted
onto the model's body, generated there, retargeted back; seed 0, one sample) with the model and with
``method="interpolation"``, and scored on the rig's own mapped joints (fingers, eyes and other unmapped joints
left out) against the clip itself: the mean joint position error over the gap frames divided by the rig's
standing height (MPJPE / height, LaFAN1's L2P is in normalised canonical coordinates instead), also in cm with
the height taken as 1.75 m. Keys: the largest position error of any joint on any key frame, over height (<= 1e-4
required). Overhead: one 75-frame in-between (keys 0-9 and 74) on a cmu_131 clip against the same call on its
key poses already on the body (median of 3 after a warm-up).

``--split``: which clips of each rig (``data.splits.split_of_key``, the rule ``kinetween prepare`` splits by, so
``held-out`` is val + test, the clips no dataset prepared from these folders trains on); ``all`` (the default) for
a rig the model was never trained on.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import kinetween.api as api
from kinetween.data.bvh import load_bvh
from kinetween.data.kinematics import global_positions
from kinetween.data.retarget import detect_mapping, standing_height
from kinetween.data.splits import SPLITS, split_of_key
from kinetween.sampling.on_rig import clear_context_cache, rig_context

RIGS = ("cmu_salsa", "cmu_131", "reactidle")
GAPS = (5, 15, 30)
PAST = 10


def windows(clips, fps: float, gap: int, n: int):
    """n (clip index, start frame in the clip's own frames) spread evenly over the clips' usable starts."""
    need = (PAST + gap + 1) / fps  # seconds
    spans = [(i, c.duration - need) for i, c in enumerate(clips) if c.duration > need + 0.1]
    total = sum(s for _, s in spans)
    out = []
    for k in range(n):
        t = (k + 0.5) * total / n
        for i, s in spans:
            if t <= s:
                out.append((i, int(t * clips[i].fps)))
                break
            t -= s
    return out


def score(model, clip, start, gap, method):
    keys = list(range(PAST)) + [PAST + gap]
    [out] = api.inbetween_clip(model, clip, keys, start_frame=start, method=method, seed=0)
    truth = clip.slice(start).resample(model.fps).slice(0, PAST + gap + 1)
    if clip.skeleton.names == model.skeleton.names:
        joints = list(range(1, clip.skeleton.num_joints))
    else:
        mapping = detect_mapping(clip.skeleton)
        joints = sorted({clip.skeleton.index(n) for _, g in mapping.body for n in g})
    P, Q = global_positions(out), global_positions(truth)
    height = standing_height(clip.skeleton)
    gap_err = np.linalg.norm(P[PAST:PAST + gap][:, joints] - Q[PAST:PAST + gap][:, joints], axis=-1).mean() / height
    key_err = np.abs(P[keys] - Q[keys]).max() / height  # every joint, fingers included
    return gap_err, key_err


def overhead(model, clip, repeats: int = 5) -> tuple[float, float]:
    """(seconds spent retargeting in one 75-frame in-between on ``clip``: the rig context, the key poses onto the
    body, the output back onto the rig; seconds of the in-between itself on the body), each the minimum over
    ``repeats`` interleaved runs (the machine is shared: the minimum is the least disturbed)."""
    from kinetween.data.motion import Motion
    from kinetween.sampling.inbetween import inbetween

    keys = list(range(PAST)) + [74]
    source = clip.resample(model.fps)
    poses = Motion(source.skeleton, model.fps, source.local_rotations[keys], source.local_positions[keys])
    ctx = rig_context(model, clip, floor_from=source)
    body_poses = ctx.to_body(poses)
    [out] = inbetween(model, body_poses, keys, seed=0)
    t_rig, t_body = [], []
    for _ in range(repeats):
        clear_context_cache()  # a clip seen for the first time (kinetween bench --only retarget: also when kept)
        t = time.perf_counter()
        c = rig_context(model, clip, floor_from=source)
        c.to_body(poses)
        c.to_rig(out, poses, keys)
        t_rig.append(time.perf_counter() - t)
        t = time.perf_counter()
        inbetween(model, body_poses, keys, seed=0)
        t_body.append(time.perf_counter() - t)
    return min(t_rig), min(t_body)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    here = Path(__file__).resolve().parents[1]
    shared = next((str(d / "shared" / "data") for d in here.parents if (d / "shared" / "data").is_dir()), None)
    ap.add_argument("--data", default=shared, help="the shared data folder (default: ../shared/data above the repo)")
    ap.add_argument("--windows", type=int, default=8)
    ap.add_argument("--rigs", default=",".join(RIGS), help="folders of the data folder to score, comma-separated "
                    "(samples: the training skeleton itself, for reference)")
    ap.add_argument("--split", default="all", choices=("all", "held-out", *SPLITS),
                    help="the clips of each rig to score, by the split rule of `kinetween prepare` (default all)")
    ap.add_argument("--checkpoint", default=None, help="a checkpoint folder (default: the shipped model)")
    args = ap.parse_args()
    model = api.load_model(args.checkpoint)
    print(f"model fps {model.fps:g}; {args.windows} windows per rig and gap; clips: {args.split}; MPJPE over the gap "
          "/ standing height (cm at 1.75 m); model and interpolation")
    wanted = {"all": {0, 1, 2}, "held-out": {1, 2}, **{name: {i} for i, name in enumerate(SPLITS)}}[args.split]
    for rig in args.rigs.split(","):
        files = [f for f in sorted((Path(args.data) / rig).glob("*.bvh")) if split_of_key(f.stem) in wanted]
        if not files:
            raise SystemExit(f"no BVH files of split {args.split} in {Path(args.data) / rig}")
        clips = [load_bvh(f) for f in files]
        cells, worst_key = [], 0.0
        for gap in GAPS:
            res = {"model": [], "interpolation": []}
            for i, start in windows(clips, model.fps, gap, args.windows):
                for method in res:
                    e, k = score(model, clips[i], start, gap, method)
                    res[method].append(e)
                    worst_key = max(worst_key, k)
            m, b = np.mean(res["model"]), np.mean(res["interpolation"])
            cells.append(f"gap {gap}: {m:.4f} vs {b:.4f} ({m / b:.2f}x; {m * 175:.1f} vs {b * 175:.1f} cm)")
        print(f"{rig:<10} {len(clips[0].skeleton.names)} joints, {len(clips)} clips | " + " | ".join(cells) +
              f" | keys max {worst_key:.1e} of height {'OK' if worst_key <= 1e-4 else 'FAIL'}")
    clip = load_bvh(sorted((Path(args.data) / "cmu_131").glob("*.bvh"))[0])
    t_rig, t_body = overhead(model, clip)
    print(f"75-frame in-between on cmu_131: retargeting {t_rig * 1000:.0f} ms, the in-between on the body "
          f"{t_body * 1000:.0f} ms: retargeting adds {100 * t_rig / t_body:.1f}%")


if __name__ == "__main__":
    main()
