"""How far a retargeted walk of another rig sits from the training data's walks, in the model's own features.

    PYTHONPATH=src python benchmarks/cmu_walk_features.py [--rig cmu_131] [--data ../shared/data]
        [--dataset datasets/bandai15_all] [--top 20]   # the Bandai dataset: kinetween prepare

The rig's clips go onto the model's body the way ``kinetween inbetween --clip`` takes them (resampled to the
model's 15 fps, ``sampling.on_rig.rig_context``, ``to_body``); their walking frames (root speed over 1 s between
0.4 and 2.5 leg lengths per second, the hips above 85% of their standing height) are compared with the walking
frames of the prepared Bandai dataset (clip names with ``walk``), the model's training data.

Printed: (1) per feature column (root height, the root's rotation relative to its facing, each joint's local 6D
rotation), the z-score of the rig's mean against the Bandai walks' mean and per-frame std, and the ratio of the
stds; also the z-score against the checkpoint's Normalizer, which is what the network sees; sorted by |z|.
(2) per joint, the angle between the mean local rotations (degrees) and that difference's axis in the joint's frame.
(3) gait and pose measures on the body: root height and stride over leg length, speed, cadence, trunk, neck and
head lean, arm swing, elbow and knee bend, the foot's pitch and toe-out; and the rig's own bone proportions
against the body's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kinetween import api
from kinetween.data.bvh import load_bvh
from kinetween.data.dataset import load_dataset
from kinetween.data.features import (
    WORLD,
    facing_yaw,
    features_to_motion,
    motion_to_features,
    turn_about_up,
)
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.retarget import detect_mapping
from kinetween.data.rotations import quat_to_rotmat, rotmat_to_quat
from kinetween.sampling.on_rig import rig_context

SEG = (("thigh", "UpperLeg", "LowerLeg"), ("shin", "LowerLeg", "Foot"), ("foot", "Foot", "Toes"),
       ("upper arm", "UpperArm", "LowerArm"), ("forearm", "LowerArm", "Hand"))


def leg_of(P, names):
    i = names.index
    return 0.5 * sum(np.linalg.norm(P[..., i(f"LowerLeg_{s}"), :] - P[..., i(f"UpperLeg_{s}"), :], axis=-1) +
                     np.linalg.norm(P[..., i(f"Foot_{s}"), :] - P[..., i(f"LowerLeg_{s}"), :], axis=-1) for s in "LR")


def walking(P, names, fps, leg, stand):
    """(T,) frames in steady walking: 1-s mean root speed in 0.4..2.5 legs/s, hips above 85% of standing."""
    h = P[:, names.index("Hips")]
    v = np.r_[0.0, np.linalg.norm(np.diff(h[:, [0, 2]], axis=0), axis=1) * fps]
    k = int(fps)
    vs = np.convolve(v, np.ones(k) / k, mode="same")
    return (vs > 0.4 * leg) & (vs < 2.5 * leg) & (h[:, 1] > 0.85 * stand)


def facing_features(features, yaw):
    """World features -> the root turned by -yaw each frame (root rotation relative to the facing)."""
    return turn_about_up(features, -yaw)


def gait(P, names, fps, leg, yaw, mask):
    """Gait and pose measures over the masked frames (T, J, 3 world positions, Y up)."""
    i = names.index
    c, s = np.cos(yaw), np.sin(yaw)
    fwd = np.stack([s, np.zeros_like(s), c], -1)
    left = np.stack([c, np.zeros_like(s), -s], -1)
    up = np.array([0.0, 1.0, 0.0])

    def lean(a, b):  # forward lean (deg) of the segment a -> b from vertical
        d = P[:, i(b)] - P[:, i(a)]
        return np.degrees(np.arctan2((d * fwd).sum(-1), d @ up))

    def side_lean(a, b):
        d = P[:, i(b)] - P[:, i(a)]
        return np.degrees(np.arctan2((d * left).sum(-1), d @ up))

    def bend(a, b, c_):
        u, w = P[:, i(b)] - P[:, i(a)], P[:, i(c_)] - P[:, i(b)]
        return np.degrees(np.arccos(np.clip((u * w).sum(-1) / np.linalg.norm(u, axis=-1) /
                                            np.linalg.norm(w, axis=-1), -1, 1)))

    h = P[:, i("Hips")]
    v = np.r_[0.0, np.linalg.norm(np.diff(h[:, [0, 2]], axis=0), axis=1) * fps]
    floor = np.percentile(np.minimum(P[:, i("Foot_L"), 1], P[:, i("Foot_R"), 1]), 5)
    sep = ((P[:, i("Foot_L")] - P[:, i("Foot_R")]) * fwd).sum(-1)  # left foot ahead of the right
    m = mask
    crossings = np.sum(np.diff(np.sign(sep[m])) != 0)  # approximate: counts within the masked runs
    cadence = crossings / max(m.sum() / fps, 1e-9)  # steps per second
    speed = v[m].mean()
    arm = {sd: np.degrees(np.arctan2(-((P[:, i(f"LowerArm_{sd}")] - P[:, i(f"UpperArm_{sd}")]) * fwd).sum(-1),
                                     -((P[:, i(f"LowerArm_{sd}")] - P[:, i(f"UpperArm_{sd}")]) @ up))) for sd in "LR"}
    toe = {sd: P[:, i(f"Toes_{sd}")] - P[:, i(f"Foot_{sd}")] for sd in "LR"}
    pitch = {sd: np.degrees(np.arctan2(toe[sd] @ up, np.linalg.norm(toe[sd][:, [0, 2]], axis=-1))) for sd in "LR"}
    toe_out = {sd: np.degrees(np.arctan2((toe[sd] * left).sum(-1) * (1 if sd == "L" else -1),
                                         (toe[sd] * fwd).sum(-1))) for sd in "LR"}
    out = {
        "lowest ankle, p5 (body units; floor 0)": np.percentile(np.minimum(P[m, i("Foot_L"), 1],
                                                                            P[m, i("Foot_R"), 1]), 5),
        "lowest ball (Toes joint), p5": np.percentile(np.minimum(P[m, i("Toes_L"), 1], P[m, i("Toes_R"), 1]), 5),
        "root height (body units)": h[m, 1].mean(),
        "root height / leg, over the lowest ankle": ((h[m, 1] - floor) / leg).mean(),
        "speed (legs/s)": speed / leg,
        "speed (body units/s)": speed,
        "cadence (steps/s)": cadence,
        "stride / leg (2 steps)": 2 * speed / max(cadence, 1e-9) / leg,
        "foot separation range / leg": (np.percentile(sep[m], 95) - np.percentile(sep[m], 5)) / leg,
        "trunk lean fwd, hips->neck (deg)": lean("Hips", "Neck")[m].mean(),
        "trunk lean sideways std (deg)": side_lean("Hips", "Neck")[m].std(),
        "spine->chest lean (deg)": lean("Spine", "Chest")[m].mean(),
        "chest->neck lean (deg)": lean("Chest", "Neck")[m].mean(),
        "neck->head lean (deg)": lean("Neck", "Head")[m].mean(),
        "upper arm fwd angle mean L/R (deg)": (arm["L"][m].mean(), arm["R"][m].mean()),
        "arm swing p95-p5 L/R (deg)": tuple(np.percentile(arm[sd][m], 95) - np.percentile(arm[sd][m], 5)
                                            for sd in "LR"),
        "upper arm abduction L (deg)": np.degrees(np.arccos(np.clip(-(
            (P[:, i("LowerArm_L")] - P[:, i("UpperArm_L")]) @ up) / np.linalg.norm(
            P[:, i("LowerArm_L")] - P[:, i("UpperArm_L")], axis=-1), -1, 1)))[m].mean(),
        "elbow bend mean L/R (deg)": tuple(bend(f"UpperArm_{sd}", f"LowerArm_{sd}", f"Hand_{sd}")[m].mean()
                                           for sd in "LR"),
        "knee bend mean / p95 L (deg)": (bend("UpperLeg_L", "LowerLeg_L", "Foot_L")[m].mean(),
                                         np.percentile(bend("UpperLeg_L", "LowerLeg_L", "Foot_L")[m], 95)),
        "foot pitch mean L/R (deg, toes up +)": (pitch["L"][m].mean(), pitch["R"][m].mean()),
        "toe-out mean L/R (deg)": (toe_out["L"][m].mean(), toe_out["R"][m].mean()),
        "hip width / leg": np.linalg.norm(P[:, i("UpperLeg_L")] - P[:, i("UpperLeg_R")], axis=-1).mean() / leg,
    }
    return out


def column_names(layout, names):
    cols = ["root x", "root height", "root z"]
    for k, j in enumerate(layout.feature_joints):
        cols += [f"{names[j]}{' (vs facing)' if k == 0 else ''} r{r}c{c}" for c in (0, 1) for r in "xyz"]
    return cols


def mean_rotation(R):
    q = np.asarray(rotmat_to_quat(R))
    q = q * np.sign(q @ q.mean(0) + 1e-12)[:, None]
    m = q.mean(0)
    return quat_to_rotmat(m / np.linalg.norm(m))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rig", default="cmu_131")
    here = Path(__file__).resolve().parents[1]
    shared = next((d / "shared" / "data" for d in here.parents if (d / "shared" / "data").is_dir()), None)
    ap.add_argument("--data", type=Path, default=shared, help="the shared data folder (default: ../shared/data)")
    ap.add_argument("--dataset", type=Path, default=here / "datasets" / "bandai15_all",
                    help="a prepared Bandai dataset (default datasets/bandai15_all)")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--top", type=int, default=20)
    args = ap.parse_args()
    model = api.load_model(args.checkpoint)
    names, layout, fps = list(model.skeleton.names), model.layout, model.fps
    ds = load_dataset(args.dataset, verify=False)
    clips = ds.meta["clips"]
    feats_b, pos_b, yaw_b, mask_b = [], [], [], []
    for s in range(len(ds.arrays["sequence_offsets"]) - 1):
        if "walk" not in Path(clips[int(ds.arrays["sequence_clip"][s])]["path"]).stem:
            continue
        f, y = ds.sequence(s)
        mo = features_to_motion(f, layout, model.skeleton, fps)
        _, P = forward_kinematics(mo.local_rotations, mo.local_positions, mo.skeleton.parents)
        feats_b.append(facing_features(f.astype(np.float64), y))
        pos_b.append(P)
        yaw_b.append(y)
    leg = float(np.median(leg_of(pos_b[0], names)))
    stand = np.median(np.concatenate([P[:, names.index("Hips"), 1] for P in pos_b]))
    for P in pos_b:
        mask_b.append(walking(P, names, fps, leg, stand))
    Fb = np.concatenate([f[m] for f, m in zip(feats_b, mask_b)])
    feats_r, pos_r, yaw_r, mask_r, rig_props = [], [], [], [], None
    files = sorted((args.data / args.rig).glob("*.bvh"))
    for path in files:
        clip = load_bvh(path)
        src = clip.resample(fps)
        ctx = rig_context(model, clip, floor_from=src)
        body = ctx.to_body(src)
        f = motion_to_features(body, layout, WORLD).astype(np.float64)
        Gr, P = forward_kinematics(body.local_rotations, body.local_positions, body.skeleton.parents)
        y = facing_yaw(P, Gr[:, layout.trajectory_joint], layout)
        feats_r.append(facing_features(f, y))
        pos_r.append(P)
        yaw_r.append(y)
        mask_r.append(walking(P, names, fps, leg, stand))
        if rig_props is None:
            rig_props = rig_proportions(clip, names)
    Fr = np.concatenate([f[m] for f, m in zip(feats_r, mask_r)])
    print(f"Bandai walks: {len(feats_b)} sequences, {len(Fb)} walking frames of {sum(map(len, feats_b))}; "
          f"{args.rig}: {len(files)} clips, {len(Fr)} walking frames of {sum(map(len, feats_r))} at {fps:g} fps; "
          f"body leg {leg:.1f}, standing hips {stand:.1f}")
    cols = column_names(layout, names)
    mb, sb = Fb.mean(0), np.maximum(Fb.std(0), 1e-3)
    mr, sr = Fr.mean(0), Fr.std(0)
    z = (mr - mb) / sb
    zn = (mr - model.normalizer.mean) / model.normalizer.std
    print(f"\n(1) feature columns by |z| of the {args.rig} walks' mean (Bandai walks' per-frame std; Normalizer)")
    print(f"{'column':<28} {'bandai mean':>11} {'std':>7} {'rig mean':>9} {'std':>7} {'z':>7} {'std ratio':>9} "
          f"{'z (norm)':>8}")
    for c in [1] + [c for c in np.argsort(-np.abs(z))[:args.top] if c not in (0, 1, 2)]:
        print(f"{cols[c]:<28} {mb[c]:>11.3f} {sb[c]:>7.3f} {mr[c]:>9.3f} {sr[c]:>7.3f} {z[c]:>7.2f} "
              f"{sr[c] / sb[c]:>9.2f} {zn[c]:>8.2f}")
    print("\n(2) per joint: angle between mean local rotations (deg), the axis of rig-mean = bandai-mean @ D "
          "(D's axis in the joint's frame), mean |z| of its six columns")
    from kinetween.data.rotations import rot6d_to_rotmat
    for k, j in enumerate(layout.feature_joints):
        sl = slice(3 + 6 * k, 9 + 6 * k)
        Rb, Rr = mean_rotation(rot6d_to_rotmat(Fb[:, sl])), mean_rotation(rot6d_to_rotmat(Fr[:, sl]))
        D = Rb.T @ Rr
        ang = np.degrees(np.arccos(np.clip((np.trace(D) - 1) / 2, -1, 1)))
        ax = np.array([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]])
        ax = ax / max(np.linalg.norm(ax), 1e-12)
        print(f"  {names[j]:<11} {ang:6.1f} deg about ({ax[0]:+.2f} {ax[1]:+.2f} {ax[2]:+.2f})  mean|z| "
              f"{np.abs(z[sl]).mean():5.2f}  max|z| {np.abs(z[sl]).max():5.2f}")
    gb = [gait(P, names, fps, leg, y, m) for P, y, m in zip(pos_b, yaw_b, mask_b) if m.sum() > 15]
    gr = [gait(P, names, fps, leg, y, m) for P, y, m in zip(pos_r, yaw_r, mask_r) if m.sum() > 15]
    print(f"\n(3) gait and pose on the body (mean over sequences; Bandai: mean [p10, p90] of {len(gb)}; "
          f"{args.rig}: per clip with walking frames)")
    for key in gb[0]:
        vb = np.array([np.atleast_1d(g[key]) for g in gb], dtype=float)
        vr = [np.atleast_1d(g[key]) for g in gr]
        fmt = lambda a: "/".join(f"{x:.2f}" for x in a)
        print(f"  {key:<38} bandai {fmt(vb.mean(0)):>13} [{fmt(np.percentile(vb, 10, axis=0))} .. "
              f"{fmt(np.percentile(vb, 90, axis=0))}]   {args.rig} " + "  ".join(fmt(v) for v in vr))
    body_props = proportions(pos_b[0][0], names)
    print("\n(4) bone lengths over leg length: the body (retargeted motion keeps these) vs the rig's own rest")
    for key in body_props:
        print(f"  {key:<16} body {body_props[key]:.3f}   {args.rig} {rig_props.get(key, float('nan')):.3f}")


def proportions(P, names):
    i = names.index
    leg = float(leg_of(P, names))
    out = {n: np.linalg.norm(P[i(f"{b}_L")] - P[i(f"{a}_L")]) / leg for n, a, b in SEG}
    out["hips->neck"] = np.linalg.norm(P[i("Neck")] - P[i("Hips")]) / leg
    out["neck->head"] = np.linalg.norm(P[i("Head")] - P[i("Neck")]) / leg
    out["hip width"] = np.linalg.norm(P[i("UpperLeg_L")] - P[i("UpperLeg_R")]) / leg
    out["shoulder width"] = np.linalg.norm(P[i("UpperArm_L")] - P[i("UpperArm_R")]) / leg
    return out


def rig_proportions(clip, names):
    """The rig's own bone proportions from its rest pose, at the body joints' mapped starts."""
    mapping = detect_mapping(clip.skeleton)
    _, P = forward_kinematics(np.tile([0.0, 0, 0, 1], (1, clip.skeleton.num_joints, 1)),
                              clip.skeleton.offsets[None], clip.skeleton.parents)
    groups = mapping.groups
    pos = np.full((len(names), 3), np.nan)
    for b, g in groups.items():
        pos[names.index(b)] = P[0, clip.skeleton.index(g[0] if not b.startswith(("Upper", "Lower", "Foot", "Toes",
                                                                                   "Hand", "Head", "Neck"))
                                                         else g[-1])]
    return proportions(pos, names)


if __name__ == "__main__":
    main()
