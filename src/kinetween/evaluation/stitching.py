"""The stitching benchmark: seeded pairs of test clips (A, B) joined at the clips' own frame rate with
transitions of 0.5 / 1 / 2 s, by the model and by the baselines (``interpolation``: lerp/slerp from A's last
frame to B's first; ``crossfade``: A's last pose moving on at A's exit velocity faded into B's first pose
moving back at B's entry velocity), all with the same placement (``sampling.stitch.place_after``).

Per seam (A -> transition at A's last frame a-1 / first new frame a; transition -> B at B's first frame b), in
metres and seconds, on global joint positions of the trajectory joint's subtree:
- ``hips_jump``: the largest change of the hips' speed between consecutive frame steps at the two frames of
  the seam (a-1 and a; b-1 and b), against the clips' own 99th percentile of that change (floored at 0.1 m/s);
- ``acc``: peak joint acceleration (second difference, largest over the joints) in the 3 frames around the
  seam (a-1, a, a+1; b-2, b-1, b), against the clips' own 99th percentile (floored at 30 m/s^2);
- ``jerk``: peak joint jerk (third difference) of the 3 samples that straddle the seam, against the clips' own
  99th percentile (floored at 30 m/s^2 times the frame rate).
Per transition: the foot skating ratio (``metrics.foot_skating_ratio``) from A's last frame to B's first; the
odd/even acceleration ratio (the larger over the smaller of the mean peak joint acceleration on odd and on even
frames inside the transition; real 30 fps clips give 1.00-1.03); the hips' mean ground speed over the gap
against A's exit and B's entry speeds (``speed_between``: within them, 10% slack).
"The clips' own" = pooled over both whole clips of the pair (A and B as recorded, before any cropping).
With an ``evaluator``: the FID of the transitions — a window of the evaluator's length (5 s at 15 fps) centred on
each transition, against windows of the clips themselves (every ``window / 2`` from each clip's start); the Real
row is the FID between two random halves of those real windows, at the transitions' set size.

``stitching_benchmark(model, data, split="test", pairs=50, seconds=(0.5, 1, 2), seed=0)`` reads the source BVH
clips of a prepared dataset's split (``meta.json`` lists them with their roots; a root that is not reachable
from here is looked for beside the dataset and the working folder) or every BVH under a folder (``clips``).
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import numpy as np

from kinetween.data.bvh import load_bvh
from kinetween.data.features import body_subtree, canonical_frame, motion_to_features
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion
from kinetween.errors import ConfigError, DatasetError
from kinetween.evaluation import metrics as M
from kinetween.sampling.inbetween import SampleConfig
from kinetween.sampling.stitch import entry_velocity, exit_velocity, stitch

__all__ = ["stitching_benchmark", "benchmark_or_skip", "load_stitch_clips", "seam_measures", "clip_measures",
           "summarise", "done_when", "format_section", "format_table", "SPEED_FLOOR", "ACC_FLOOR", "SECONDS", "PAIRS"]

SECONDS = (0.5, 1.0, 2.0)
PAIRS = 50
SPEED_FLOOR = 0.1  # m/s
ACC_FLOOR = 30.0  # m/s^2
UNIT_TO_M = 0.01  # the data is in centimetres
CROP_S = 3.0  # A's last and B's first seconds are stitched; the clips' own statistics use the whole clips
MIN_CLIP_S = 1.0
METHODS = ("model", "interpolation", "crossfade")


# ------------------------------------------------------------------------------------------------- clips

def _resolve_root(root: str, dataset: Path) -> Path | None:
    p = Path(root)
    candidates = [p] if p.is_absolute() else [Path.cwd() / p, dataset / p, *(q / p for q in dataset.parents)]
    return next((c for c in candidates if c.is_dir()), None)


def load_stitch_clips(data, split: str = "test", clips=None) -> tuple[list[str], list[Motion]]:
    """(names, motions): the source clips of ``split`` of the prepared dataset ``data`` (read from its
    meta.json), or, with ``clips`` (a folder or a BVH file) or ``data`` a folder of BVH files, every BVH there."""
    folder = Path(clips) if clips is not None else Path(data)
    if clips is None and (folder / "meta.json").is_file():
        from kinetween.data.dataset import load_dataset

        meta = load_dataset(folder, verify=False).meta
        listed = [c for c in meta.get("clips", []) if c.get("split") == split]
        if not listed:
            raise DatasetError(f"{folder}: meta.json lists no {split} clips")
        roots = [_resolve_root(r, folder) for r in meta.get("roots", [])]
        paths = []
        for c in listed:
            root = roots[c["root"]] if c["root"] < len(roots) else None
            if root is None or not (root / c["path"]).is_file():
                raise DatasetError(f"{folder}: the source clip {c['path']} (root {meta['roots'][c['root']]!r}) is "
                                   "not reachable from here; pass the clips' folder (--stitch-clips DIR)")
            paths.append(root / c["path"])
    else:
        if not folder.exists():
            raise DatasetError(f"{folder}: no such file or folder")
        paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() == ".bvh") if folder.is_dir() else [folder]
        if not paths:
            raise DatasetError(f"{folder}: no .bvh files")
    return [p.stem for p in paths], [load_bvh(p) for p in paths]


# ------------------------------------------------------------------------------------------------- measures

def _positions(m: Motion, joints) -> np.ndarray:
    return forward_kinematics(m.local_rotations, m.local_positions, m.skeleton.parents)[1][:, joints] * UNIT_TO_M


def _series(p: np.ndarray, hips: int, fps: float):
    """p (T, J, 3) metres -> (speed change at frames 1..T-2, peak acceleration at frames 1..T-2, peak jerk of
    the samples i = 1..T-3 (frames i-1..i+2)), each indexed by frame (NaN where undefined)."""
    T = len(p)
    dspeed, acc, jerk = (np.full(T, np.nan) for _ in range(3))
    if T >= 3:
        speed = np.linalg.norm(np.diff(p[:, hips], axis=0), axis=-1) * fps
        dspeed[1:-1] = np.abs(np.diff(speed))
        acc[1:-1] = np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=-1).max(axis=1) * fps ** 2
    if T >= 4:
        jerk[1:-2] = np.linalg.norm(p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3], axis=-1).max(axis=1) * fps ** 3
    return dspeed, acc, jerk


def _odd_even(acc: np.ndarray) -> float:
    odd, even = np.nanmean(acc[1::2]), np.nanmean(acc[0::2])
    lo = min(odd, even)
    return float(max(odd, even) / lo) if lo > 0 else float("nan")


def clip_measures(m: Motion, joints, hips: int, feet) -> dict:
    """The clip's own series (for the pooled percentiles), odd/even acceleration ratio and foot skating."""
    p = _positions(m, joints)
    dspeed, acc, jerk = _series(p, hips, m.fps)
    return {"dspeed": dspeed[np.isfinite(dspeed)], "acc": acc[np.isfinite(acc)], "jerk": jerk[np.isfinite(jerk)],
            "odd_even": _odd_even(acc[1:-1]) if m.num_frames >= 6 else float("nan"),
            "foot_skating": M.foot_skating_ratio(p[:, feet] / UNIT_TO_M, m.fps)}


def own_limits(ca: dict, cb: dict, fps: float) -> dict:
    """The pair's own 99th percentiles, floored."""
    pct = lambda k: float(np.percentile(np.concatenate([ca[k], cb[k]]), 99))  # noqa: E731
    return {"hips_jump": max(pct("dspeed"), SPEED_FLOOR), "acc": max(pct("acc"), ACC_FLOOR),
            "jerk": max(pct("jerk"), ACC_FLOOR * fps)}


def seam_measures(out: Motion, a_len: int, transition: int, joints, hips: int, feet, limits: dict,
                  v_exit: float, v_entry: float) -> dict:
    """The measures of one stitched motion (A's ``a_len`` frames, ``transition`` new ones, then B)."""
    fps = out.fps
    p = _positions(out, joints)
    dspeed, acc, jerk = _series(p, hips, fps)
    a, b = a_len, a_len + transition
    seams = {"a": {"hips_jump": np.nanmax(dspeed[[a - 1, a]]), "acc": np.nanmax(acc[[a - 1, a, a + 1]]),
                   "jerk": np.nanmax(jerk[[a - 2, a - 1, a]])},
             "b": {"hips_jump": np.nanmax(dspeed[[b - 1, b]]), "acc": np.nanmax(acc[[b - 2, b - 1, b]]),
                   "jerk": np.nanmax(jerk[[b - 2, b - 1, b]])}}
    for s in seams.values():
        for k in list(s):
            s[k] = float(s[k])
            s[f"{k}_ratio"] = s[k] / limits[k]
    inner = acc[a + 1:b - 1]
    ground = p[a - 1:b + 1, hips][:, [0, 2]]
    mean_speed = float(np.linalg.norm(np.diff(ground, axis=0), axis=-1).sum() / ((transition + 1) / fps))
    lo, hi = min(v_exit, v_entry), max(v_exit, v_entry)
    return {"seams": seams,
            "foot_skating": M.foot_skating_ratio(p[a - 1:b + 1, feet] / UNIT_TO_M, fps),
            "odd_even": _odd_even(inner) if len(inner) >= 4 else float("nan"),
            "mean_speed": mean_speed, "exit_speed": v_exit, "entry_speed": v_entry,
            "speed_between": bool(0.9 * lo - 0.05 <= mean_speed <= 1.1 * hi + 0.05)}


def _quantiles(x) -> dict:
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], dtype=np.float64)
    if not len(x):
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "max": float(x.max())}


def summarise(rows: list[dict]) -> dict:
    """Per-transition rows of one method and length -> the figures of the report and the README."""
    seams = [s for r in rows for s in r["seams"].values()]
    oe = [r["odd_even"] for r in rows if np.isfinite(r["odd_even"])]
    return {
        "transitions": len(rows), "seams": len(seams),
        "hips_jump_within_own": float(np.mean([s["hips_jump_ratio"] <= 1.0 for s in seams])),
        "acc_within_1.5x_own": float(np.mean([s["acc_ratio"] <= 1.5 for s in seams])),
        "hips_jump_ratio": _quantiles([s["hips_jump_ratio"] for s in seams]),
        "acc_ratio": _quantiles([s["acc_ratio"] for s in seams]),
        "jerk_ratio": _quantiles([s["jerk_ratio"] for s in seams]),
        "seam_acc_mps2": _quantiles([s["acc"] for s in seams]),
        "foot_skating": float(np.mean([r["foot_skating"] for r in rows])),
        "odd_even": _quantiles(oe) | {"within_1.25": float(np.mean([v <= 1.25 for v in oe])) if oe else None},
        "speed_between": float(np.mean([r["speed_between"] for r in rows])),
    }


# ------------------------------------------------------------------------------------------------- benchmark

def _window(m: Motion, centre_s: float, evaluator):
    """The evaluator's input window of ``m`` centred on ``centre_s`` seconds (at the evaluator's fps, canonical at
    its first frame): (features (W, F), pad_mask (W,)); padded at the end when ``m`` is shorter."""
    import torch

    m = m.resample(evaluator.fps)
    W = evaluator.window
    start = int(np.clip(round(centre_s * evaluator.fps) - W // 2, 0, max(0, m.num_frames - W)))
    piece = m.slice(start, min(start + W, m.num_frames))
    f = motion_to_features(piece, evaluator.layout, canonical_frame(piece, evaluator.layout, 0))
    n = len(f)
    f = np.concatenate([f, np.repeat(f[-1:], W - n, axis=0)])
    return torch.from_numpy(f.astype(np.float32)), torch.arange(W) >= n


def _fid_rows(evaluator, windows: dict, motions, seed: int) -> dict:
    """{method: {seconds: FID}} of the transition windows against real windows cut from the clips, and the
    real-vs-real FID of two disjoint random halves of the real windows at the transitions' set size."""
    import torch

    real = [_window(m, (k + evaluator.window / 2) / evaluator.fps, evaluator) for m in motions
            for k in range(0, max(1, int(m.duration * evaluator.fps) - evaluator.window + 1), evaluator.window // 2)]
    emb = lambda ws: evaluator.embed_features(torch.stack([w[0] for w in ws]),  # noqa: E731
                                              torch.stack([w[1] for w in ws]))
    e_real = emb(real)
    out = {m: {s: float(M.fid(emb(ws), e_real)) for s, ws in by_s.items() if ws} for m, by_s in windows.items()}
    n = min(len(next(iter(next(iter(windows.values())).values()))), len(e_real) // 2)
    rng = np.random.default_rng([seed, 19])
    halves = [rng.permutation(len(e_real)) for _ in range(5)]
    out["real"] = float(np.mean([M.fid(e_real[h[:n]], e_real[h[n:2 * n]]) for h in halves]))
    out["sizes"] = {"real_windows": len(e_real), "per_set": n}
    return out


def _pairs(n: int, count: int, seed: int) -> list[tuple[int, int]]:
    rng = np.random.default_rng([seed, 18])
    return [tuple(int(i) for i in rng.choice(n, size=2, replace=False)) for _ in range(count)]


def stitching_benchmark(model, data=None, split: str = "test", pairs: int = PAIRS, seconds=SECONDS, seed: int = 0,
                        *, clips=None, methods=None, config: SampleConfig = SampleConfig(), layout=None,
                        fps: float | None = None, progress: bool = False, keep_rows: bool = False,
                        evaluator=None) -> dict:
    """Stitch ``pairs`` seeded pairs of ``split`` clips (see the module docstring) with each method at each length
    in ``seconds`` and summarise. ``model`` None scores the baselines only (``layout``, or the dataset's, gives
    the conventions). ``fps``: resample the clips to this rate first (default: their own, the most common one).
    Returns a JSON-ready dict: config, real (the clips' own odd/even ratio), and per method and length the
    ``summarise`` figures (``rows``: every transition's measures too, with ``keep_rows``)."""
    t0 = time.perf_counter()
    names, motions = load_stitch_clips(data, split, clips)
    rate = float(fps) if fps else Counter(m.fps for m in motions).most_common(1)[0][0]
    motions = [m if abs(m.fps - rate) < 1e-6 else m.resample(rate) for m in motions]
    keep = [i for i, m in enumerate(motions) if m.num_frames >= MIN_CLIP_S * rate]
    if len(keep) < 2:
        raise DatasetError(f"stitching benchmark: fewer than 2 clips of at least {MIN_CLIP_S:g} s")
    names, motions = [names[i] for i in keep], [motions[i] for i in keep]
    if layout is None:
        layout = model.layout if model is not None else _dataset_layout(data, clips, motions)
    methods = [m for m in (methods or METHODS) if m != "model" or model is not None]
    if pairs < 1:
        raise ConfigError(f"stitching benchmark: pairs must be >= 1, got {pairs}")
    sk = motions[0].skeleton
    joints = body_subtree(sk.parents, layout.trajectory_joint)
    hips = joints.index(layout.trajectory_joint)
    feet = [joints.index(j) for j in M.foot_joints(sk.names) if j in joints]
    own = {}
    crop = int(round(CROP_S * rate))
    plan = _pairs(len(motions), pairs, seed)
    rows = {m: {str(s): [] for s in seconds} for m in methods}
    windows = {m: {str(s): [] for s in seconds} for m in methods}  # evaluator inputs around each transition
    timing = {m: 0.0 for m in methods}
    from tqdm import tqdm

    with tqdm(total=len(plan) * len(seconds) * len(methods), desc="stitching", disable=not progress) as bar:
        for k, (i, j) in enumerate(plan):
            for c in (i, j):
                if c not in own:
                    own[c] = clip_measures(motions[c], joints, hips, feet)
            limits = own_limits(own[i], own[j], rate)
            a, b = motions[i].slice(max(0, motions[i].num_frames - crop)), motions[j].slice(0, crop)
            v_exit = float(np.linalg.norm(exit_velocity(a, layout))) * UNIT_TO_M
            v_entry = float(np.linalg.norm(entry_velocity(b, layout))) * UNIT_TO_M
            for s in seconds:
                n = max(1, int(round(s * rate)))
                for method in methods:
                    t = time.perf_counter()
                    out = stitch(model if method == "model" else None, [a, b], transition=n, seed=seed + k,
                                 config=config, method=method, layout=layout)
                    timing[method] += time.perf_counter() - t
                    r = seam_measures(out, a.num_frames, n, joints, hips, feet, limits, v_exit, v_entry)
                    r["pair"] = [names[i], names[j]]
                    rows[method][str(s)].append(r)
                    if evaluator is not None:
                        windows[method][str(s)].append(_window(out, (a.num_frames + n / 2) / rate, evaluator))
                    bar.update(1)
    real_oe = [own[c]["odd_even"] for c in own if np.isfinite(own[c]["odd_even"])]
    result = {
        "config": {"data": str(clips or data), "split": split, "pairs": len(plan), "seconds": list(seconds),
                   "fps": rate, "seed": seed, "clips": len(motions), "methods": methods,
                   "transition_frames": {str(s): max(1, int(round(s * rate))) for s in seconds},
                   "floors": {"hips_jump_mps": SPEED_FLOOR, "acc_mps2": ACC_FLOOR, "jerk_mps3": ACC_FLOOR * rate},
                   "sampler": config.sampler, "num_inference_steps": config.num_inference_steps,
                   "noise_scale": config.noise_scale,
                   "seconds_per_stitch": {m: timing[m] / max(1, len(plan) * len(seconds)) for m in methods},
                   "total_seconds": None},
        "real": {"odd_even": _quantiles(real_oe), "clips": len(own),
                 "foot_skating": float(np.mean([own[c]["foot_skating"] for c in own]))},
        "methods": {m: {s: summarise(r) for s, r in by_s.items()} for m, by_s in rows.items()},
    }
    if evaluator is not None:
        result["fid"] = _fid_rows(evaluator, windows, motions, seed)
    result["done_when"] = done_when(result)
    if keep_rows:
        result["rows"] = rows
    result["config"]["total_seconds"] = time.perf_counter() - t0
    return result


def _dataset_layout(data, clips, motions):
    if data is not None and (Path(data) / "meta.json").is_file():
        from kinetween.data.dataset import load_dataset

        return load_dataset(data, verify=False).layout
    from kinetween.data.features import make_layout

    return make_layout(motions)


def done_when(result: dict) -> dict:
    """Issue 18's thresholds on the model's rows (all lengths pooled): hips jump within own for >= 95% of seams,
    seam acceleration within 1.5x own for >= 95%, every odd/even ratio <= 1.25 with a median <= 1.10, and the
    model below both baselines on foot skating and median seam acceleration at every length."""
    meth = result["methods"]
    if "model" not in meth:
        return {}
    out = {}
    for s, d in meth["model"].items():
        beat = {b: (d["foot_skating"] <= meth[b][s]["foot_skating"]
                    and d["acc_ratio"]["median"] <= meth[b][s]["acc_ratio"]["median"]) for b in meth if b != "model"}
        out[s] = {"hips_jump": d["hips_jump_within_own"] >= 0.95, "acc": d["acc_within_1.5x_own"] >= 0.95,
                  "odd_even": (d["odd_even"]["max"] or 0) <= 1.25 and (d["odd_even"]["median"] or 0) <= 1.10,
                  "beats_baselines": all(beat.values())}
    return out


def benchmark_or_skip(model, data, *, split: str = "test", pairs: int = PAIRS, seed: int = 0,
                      config: SampleConfig = SampleConfig(), clips=None, layout=None, evaluator=None) -> dict:
    """``stitching_benchmark`` as ``evaluate`` runs it: {"skipped": why} when the clips cannot be read (a prepared
    dataset whose source clips are not reachable from here, and no ``clips`` folder given)."""
    try:
        result = stitching_benchmark(model, data, split, pairs=pairs, seed=seed, clips=clips, config=config,
                                     layout=layout, evaluator=evaluator)
    except DatasetError as err:
        return {"skipped": str(err)}
    return result


LABELS = {"model": "Model", "interpolation": "Interpolation", "crossfade": "Crossfade"}


def format_table(result: dict) -> list[str]:
    """Markdown lines: one row per method and transition length."""
    head = ["method", "transition", "hips jump ≤ own", "seam acc ≤ 1.5× own", "seam acc / own (median, p95)",
            "seam jerk / own (median)", "foot skating", "odd/even (median, max)", "avg speed between"]
    fid = result.get("fid")
    if fid:
        head.append(f"FID (real {fid['real']:.0f})")
    rows = []
    for method, by_s in result["methods"].items():
        for s, d in by_s.items():
            oe = d["odd_even"]
            rows.append([LABELS.get(method, method), f"{float(s):g} s ({result['config']['transition_frames'][s]})",
                         f"{d['hips_jump_within_own']:.0%}", f"{d['acc_within_1.5x_own']:.0%}",
                         f"{d['acc_ratio']['median']:.2f}, {d['acc_ratio']['p95']:.2f}",
                         f"{d['jerk_ratio']['median']:.2f}", f"{d['foot_skating']:.3f}",
                         f"{oe['median']:.2f}, {oe['max']:.2f}" if oe["median"] is not None else "–",
                         f"{d['speed_between']:.0%}"] + ([f"{fid[method][s]:.0f}"] if fid else []))
    return (["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            + ["| " + " | ".join(r) + " |" for r in rows] + [""])


def format_section(result: dict) -> list[str]:
    """The report's stitching section (Markdown lines)."""
    lines = ["## Stitching (clip frame rate)", ""]
    if not result or "skipped" in result:
        return lines + [f"Skipped: {(result or {}).get('skipped', 'not run')}.", ""]
    c, real = result["config"], result["real"]
    lines += [f"{c['pairs']} seeded pairs (seed {c['seed']}) of {c['split']} clips ({c['clips']} clips) joined at "
              f"{c['fps']:g} fps with the same placement for every method. Per seam: the hips' speed change and "
              "the peak joint acceleration (3 frames around the seam) against the pair's own 99th percentiles "
              f"(floored at {c['floors']['hips_jump_mps']:g} m/s and {c['floors']['acc_mps2']:g} m/s²); foot "
              "skating from A's last frame to B's first; the odd/even-frame acceleration ratio inside the "
              f"transition (the clips themselves: median {real['odd_even']['median']:.3f}, foot skating "
              f"{real['foot_skating']:.4f}); 'avg speed between': the hips' mean ground speed over the gap lies "
              "between A's exit and B's entry speed.", ""]
    lines += format_table(result)
    dw = result.get("done_when") or {}
    if dw:
        lines += ["Issue 18's thresholds on the model (hips jump ≥ 95%, seam acceleration ≥ 95%, odd/even max ≤ 1.25 "
                  "and median ≤ 1.10, below both baselines on foot skating and median seam acceleration): "
                  + "; ".join(f"{float(s):g} s: " + ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in d.items())
                              for s, d in dw.items()), ""]
    return lines
