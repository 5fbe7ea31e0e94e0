"""``evaluate``: the in-betweening benchmark (LaFAN1 protocol), the distribution metrics of the paper's table 1 and
physical measures, for the baselines and (when given) a model, on a prepared dataset's test split or a folder of
BVH clips. Everything is scored through ``canonical.canonicalize``; see docs/reference.md section 3.

In-betweening: ``benchmark.inbetweening_benchmark`` (the LaFAN1 protocol; its module says how).
Distribution: each full-length test window is a condition with |c| random key frames; the generated windows and
the real ones (canonical at frame 0) are embedded by the evaluator. Each repeat splits the real windows into two
random disjoint halves A and B: ``real`` FID is FID(A, B), a method's FID is FID(generated from A's keys, B), so
both compare sets of the same sizes and the Real row is what a perfect generator would score (FID is biased
upwards for small sets). Diversity: 300 pairs of all generated windows; Multimodality: several samples of a
subset of conditions. Mean and 95% interval over repeats, each with fresh splits, keys and samples.
Every generation goes through ``sampling.inbetween.inbetween_windows`` (the path of a user's in-between); the only
keys imposed here are the diagnostic variants (the same generation without a blend, or with a 2-frame one).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from kinetween.assets import DEFAULT_EVALUATOR
from kinetween.data.bvh import load_bvh
from kinetween.data.dataset import Dataset, load_dataset
from kinetween.data.features import WORLD, facing_yaw, motion_to_features, reference_frame, to_frame
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.skeleton import skeleton_to_json
from kinetween.errors import ConfigError, DatasetError
from kinetween.evaluation import metrics as M
from kinetween.evaluation.benchmark import (BASELINES, BENCH_STRIDE, CONTEXT, TRANSITIONS, UNIT_TO_M,
                                            benchmark_windows, generate_windows, inbetweening_benchmark,
                                            random_key_masks, score_transition, scored_joints, scored_position_std,
                                            split_windows, validation_benchmark)
from kinetween.evaluation.canonical import canonicalize, position_stats
from kinetween.evaluation.evaluator import load_evaluator
from kinetween.evaluation.stitching import PAIRS as STITCH_PAIRS, benchmark_or_skip
from kinetween.fileio import display_path
from kinetween.sampling.inbetween import SampleConfig, check_skeleton, impose_keys
from kinetween.version import __version__

__all__ = ["evaluate", "DEFAULT_EVALUATOR", "load_test_data", "score_transition", "CONTEXT", "TRANSITIONS",
           "KEY_COUNTS", "validation_benchmark", "scored_position_std"]

KEY_COUNTS = (10, 20)  # |c| of the paper's table 1
FULL = dict(samples=10, repeats=20, bench_windows=None, dist_windows=None, mm_conditions=20, stitch_windows=64,
            stats_windows=1024, examples=3)
QUICK = dict(samples=3, repeats=3, bench_windows=8, dist_windows=16, mm_conditions=4, stitch_windows=8,
             stats_windows=64, examples=1)
STITCH_QUICK_PAIRS = 4  # pairs of the stitching benchmark with --quick (full: STITCH_PAIRS)


# --------------------------------------------------------------------------------------- test data

def load_test_data(data, conventions) -> tuple[Dataset, str]:
    """A prepared dataset, or a folder (or file) of BVH clips prepared in memory with ``conventions``' (a model or
    an evaluator) layout, fps and window, every clip a test clip; a clip of another rig is retargeted onto the
    body first (``_onto_body``; meta["retargeted"]: {file: absent body joints}, also ``Dataset.sequence_present``, so
    the scores leave those joints out). Returns (dataset, "dataset" | "bvh")."""
    path = Path(data)
    if (path / "meta.json").is_file():
        return load_dataset(path), "dataset"
    files = sorted(p for p in path.rglob("*") if p.suffix.lower() == ".bvh") if path.is_dir() else [path]
    if not path.exists() or not files or not files[0].is_file():
        raise DatasetError(f"{path}: neither a prepared dataset (meta.json) nor a folder of .bvh files")
    c = conventions
    window, min_frames = int(c.window), max(2, int(c.window) // 3)
    feats, yaws, offsets, rows, retargeted, present = [], [], [0], [], {}, []
    for f in files:
        m = load_bvh(f)
        if m.skeleton.names != c.skeleton.names or m.skeleton.parents != c.skeleton.parents:
            m, retargeted[str(f)] = _onto_body(m, c, f)
        if hasattr(c, "denoiser"):
            check_skeleton(c, m, str(f))
        m = m.resample(c.fps)
        n = m.num_frames
        if n < min_frames:
            continue
        feats.append(motion_to_features(m, c.layout, WORLD))
        g_rot, g_pos = forward_kinematics(m.local_rotations, m.local_positions, m.skeleton.parents)
        yaws.append(facing_yaw(g_pos, g_rot[:, c.layout.trajectory_joint], c.layout).astype(np.float32))
        cuts = [(s, window) for s in range(0, n - window + 1, window)] if n > window else [(0, n)]
        rest = n - sum(w for _, w in cuts)
        if n > window and rest >= min_frames:
            cuts.append((n - rest, rest))
        rows += [(len(offsets) - 1, s, w) for s, w in cuts]
        offsets.append(offsets[-1] + n)
        present.append([name not in retargeted.get(str(f), ()) for name in c.skeleton.names])
    if not rows:
        raise DatasetError(f"{path}: no clip has {min_frames} frames at {c.fps:g} fps")
    w = np.asarray(rows, dtype=np.int64)
    arrays = {"features": np.concatenate(feats), "yaw": np.concatenate(yaws),
              "sequence_offsets": np.asarray(offsets, dtype=np.int64)}
    for split in ("train", "val", "test"):  # every clip is a test clip; "train" only feeds the L2P statistics
        arrays[f"windows_{split}"] = w if split != "val" else w[:0]
        arrays[f"window_yaw_{split}"] = np.zeros(len(arrays[f"windows_{split}"]), dtype=np.float32)
    meta = {"fps": float(c.fps), "window": window, "source": str(path), "files": len(files),
            "retargeted": retargeted}
    return Dataset(meta, c.layout, c.skeleton, c.normalizer, arrays, path, np.asarray(present, dtype=bool)), "bvh"


def _onto_body(motion, conventions, path):
    """A clip of another rig -> (the clip on the conventions' body, the body joints it lacks), through the mapping
    detected from its joint names and hierarchy (``data.retarget``); those joints keep the body's standing pose
    relative to their parent, in the truth as in what is scored against it. DatasetError when it does not map."""
    from kinetween.data.retarget import detect_mapping, make_body, rig_to_body
    from kinetween.errors import RetargetError

    try:
        body = make_body(conventions.skeleton, conventions.layout.local_positions)
        on_body, mask = rig_to_body(motion, detect_mapping(motion.skeleton), body=body)
    except RetargetError as err:
        what = "checkpoint" if hasattr(conventions, "denoiser") else "evaluator"
        raise DatasetError(f"{path}: skeleton does not match the {what}'s and does not map onto its body: "
                           f"{err}") from None
    names = body.skeleton.names
    return on_body, [names[b] for b in range(1, len(names)) if not mask[b]]


def _check_compatible(ds: Dataset, other, what: str) -> None:
    if other is None:
        return
    a, b = other.layout, ds.layout
    if (a.feature_joints != b.feature_joints or a.trajectory_joint != b.trajectory_joint
            or abs(float(other.fps) - ds.fps) > 1e-6 or int(other.window) != ds.window):
        raise ConfigError(f"{what} was trained on {len(other.layout.feature_joints)} feature joints at "
                          f"{float(other.fps):g} fps, {other.window}-frame windows; the test data has "
                          f"{len(ds.layout.feature_joints)} at {ds.fps:g} fps, {ds.window}-frame windows")


# --------------------------------------------------------------------------------------- generation

def _frame0(x, layout, parents):
    """Re-canonicalise (N, W, F) at frame 0 (the evaluator's convention)."""
    f = reference_frame(x, layout, parents, 0)
    return to_frame(x.double(), f).float()


# --------------------------------------------------------------------------------------- scoring

def _ci(values) -> dict:
    m, h = M.mean_and_ci95(values)
    return {"mean": m, "ci95": h}


def _distribution(model, evaluator, ds, real, s, cfg, gen, bar, rng, result):
    lay, sk, parents = ds.layout, ds.skeleton, ds.skeleton.parents
    emb_real = evaluator.embed_features(real)
    N, W = real.shape[:2]
    half = N // 2
    rows = {"real": {"fid": [], "diversity": []}}
    methods = ["zero_velocity", "interpolation"] + (["model"] if model is not None else [])
    for m in methods:
        rows[m] = {str(k): {"fid": [], "diversity": [], "multimodality": []} for k in KEY_COUNTS}
    phys = result["physical"]
    real_s = canonicalize(real, lay, sk, reference_index=0)
    feet = M.foot_joints(sk.names)
    skate = lambda sc: {"ratio": M.foot_skating_ratio(sc.positions[:, :, feet], ds.fps),  # noqa: E731
                        "ratio_avg5": M.foot_skating_ratio(sc.positions[:, :, feet], ds.fps, smooth_frames=5)}
    phys["foot_skating"] = {"real": skate(real_s)}
    for r in range(s["repeats"]):
        perm = rng.permutation(N)
        part_a, part_b = perm[:half], perm[half:2 * half]
        rows["real"]["fid"].append(M.fid(emb_real[part_a], emb_real[part_b]))
        rows["real"]["diversity"].append(M.diversity(emb_real, 300, rng))
        for k in KEY_COUNTS:
            kmask = random_key_masks(N, W, min(k, W), rng)
            mm_idx = rng.choice(N, size=min(s["mm_conditions"], N), replace=False)
            extra = np.repeat(mm_idx, s["samples"] - 1)
            idx = torch.from_numpy(np.concatenate([np.arange(N), extra]))
            known, km = real[idx], kmask[idx]
            for m in methods:
                post, pre = generate_windows(model, BASELINES.get(m, m), known, km, torch.zeros_like(km), cfg, gen,
                                             bar, return_raw=True)
                emb = evaluator.embed_features(_frame0(post, lay, parents))
                row = rows[m][str(k)]
                row["fid"].append(M.fid(emb[part_a], emb_real[part_b]))  # same sizes as the Real row
                row["diversity"].append(M.diversity(emb[:N], 300, rng))
                if m == "model" and s["samples"] >= 2:
                    groups = np.stack([np.concatenate([emb[i:i + 1], emb[N:][extra == i]]) for i in mm_idx])
                    row["multimodality"].append(M.multimodality(groups, 10, rng))
                if r == 0:
                    _physical_random(phys, m, k, pre[:N], post[:N], real[:N], kmask, real_s, skate, ds)
    out = {"real": {key: _ci(v) for key, v in rows["real"].items()}}
    for m in methods:
        out[m] = {k: {key: (_ci(v) if v else None) for key, v in d.items()} for k, d in rows[m].items()}
    out["sizes"] = {"real_windows": N, "half": half, "mm_conditions": int(min(s["mm_conditions"], N)),
                    "samples_per_condition": s["samples"], "repeats": s["repeats"]}
    result["distribution"] = out


def _physical_random(phys, method, k, pre, post, real, kmask, real_s, skate, ds):
    """Keyframe error (of ``pre``, before the overwrite), velocity pop (after it, without and with a 2-frame blend)
    and foot skating (of ``post``, the output) of one method's generations with |c| = k random keys, all in the real
    windows' frame."""
    lay, sk = ds.layout, ds.skeleton
    frame = reference_frame(real, lay, sk.parents, 0)
    sc = lambda x: canonicalize(x, lay, sk, frame=frame)  # noqa: E731
    mask = kmask.numpy()
    pop = phys.setdefault("velocity_pop_mps", {})
    pop.setdefault("real", {})[str(k)] = M.velocity_pop(real_s.body_positions, mask, UNIT_TO_M, ds.fps)
    post0 = sc(impose_keys(pre, real, kmask, 0))
    pop.setdefault(method, {})[str(k)] = M.velocity_pop(post0.body_positions, mask, UNIT_TO_M, ds.fps)
    if method == "model":
        post2 = sc(impose_keys(pre, real, kmask, 2))
        pop.setdefault("model_blend2", {})[str(k)] = M.velocity_pop(post2.body_positions, mask, UNIT_TO_M, ds.fps)
        phys.setdefault("keyframe_error_m", {}).setdefault("model", {})[f"keys_{k}"] = M.keyframe_error(
            sc(pre).body_positions, real_s.body_positions, mask, UNIT_TO_M)
    phys["foot_skating"].setdefault(method, {})[str(k)] = skate(sc(post))


def _stitches(model, ds, real, cfg, gen, bar, result):
    """Synthetic stitches: the first and last CONTEXT frames of a window are keys; jerk around both seams."""
    lay, sk = ds.layout, ds.skeleton
    N, W = real.shape[:2]
    kmask = torch.zeros(W, dtype=torch.bool)
    kmask[:CONTEXT], kmask[W - CONTEXT:] = True, True
    seams = [CONTEXT, W - CONTEXT]
    frame = reference_frame(real, lay, sk.parents, 0)
    jerk = lambda x: M.seam_jerk(canonicalize(x, lay, sk, frame=frame).body_positions, seams, ds.fps,  # noqa: E731
                                 unit_to_m=UNIT_TO_M)
    no_pad = torch.zeros(N, W, dtype=torch.bool)
    out = {"real": jerk(real),
           "interpolation": jerk(generate_windows(None, BASELINES["interpolation"], real, kmask.expand(N, W), no_pad,
                                                  cfg, gen))}
    if model is not None:
        post, pre = generate_windows(model, "model", real, kmask.expand(N, W), no_pad, cfg, gen, bar, return_raw=True)
        out["model"] = jerk(post)
        out["model_blend2"] = jerk(impose_keys(pre, real, kmask, 2))
    out["seams"], out["windows"] = seams, N
    result["physical"]["seam_jerk"] = out


# --------------------------------------------------------------------------------------- entry point

def _clean(x):
    """JSON-ready: numpy scalars to floats, non-finite floats to None, tensors to rounded lists."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, torch.Tensor):
        return np.round(x.double().numpy(), 5).tolist()
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def evaluate(model, data, *, evaluator_path=None, samples: int | None = None, quick: bool = False, seed: int = 0,
             config: SampleConfig = SampleConfig(), repeats: int | None = None, progress: bool = True,
             split: str = "test", bench_windows: int | None = None, stitching: bool = True,
             stitch_pairs: int | None = None, stitch_clips=None) -> dict:
    """Score the baselines and ``model`` (None: baselines only) on ``data`` (a prepared dataset's test split, or a
    folder of BVH clips, all test clips). ``evaluator_path`` (None: the distribution metrics are skipped).
    ``quick`` shrinks windows, samples and repeats to run in about a minute; ``bench_windows`` thins the
    in-betweening windows to that many (evenly spread; None: the plan's). ``split="val"`` scores a prepared
    dataset's validation split instead, for choosing settings (never choose them on the test split). ``stitching``
    also runs the stitching benchmark (evaluation/stitching.py: ``stitch_pairs`` pairs of the split's source clips
    at their own frame rate, or of the BVH clips in ``stitch_clips``) into ``result["stitching"]``. Returns a JSON-serialisable dict:
    inbetweening / distribution / physical / config (plus ``examples``: a few motions for the report)."""
    t0 = time.perf_counter()
    evaluator = load_evaluator(evaluator_path) if evaluator_path is not None else None
    conventions = model if model is not None else evaluator
    if conventions is None and not (Path(data) / "meta.json").is_file():
        raise ConfigError("evaluate: a folder of BVH clips needs a model or an evaluator for its conventions")
    ds, source = load_test_data(data, conventions)
    if split != "test" and source != "dataset":
        raise ConfigError(f"evaluate: --split {split} needs a prepared dataset; a folder of BVH clips is all test clips")
    _check_compatible(ds, model, "the model")
    _check_compatible(ds, evaluator, "the evaluator")
    s = dict(QUICK if quick else FULL)
    if samples is not None:
        s["samples"] = int(samples)
    if repeats is not None:
        s["repeats"] = int(repeats)
    if bench_windows is not None:
        s["bench_windows"] = int(bench_windows)
    if s["samples"] < 1 or s["repeats"] < 1:
        raise ConfigError(f"evaluate: samples and repeats must be >= 1, got {s['samples']}, {s['repeats']}")
    if model is not None:
        model.denoiser.eval()
    rng = np.random.default_rng([seed, 7])
    gen = torch.Generator().manual_seed(seed)
    rows = []
    bench_windows = benchmark_windows(ds, split, s["bench_windows"], sources=rows)
    present = scored_joints(ds, split, rows)  # retargeted clips' absent joints are left out of the scores
    if len(bench_windows) == 0:
        raise DatasetError(f"{data}: no test window has the {bench_windows.shape[1]} frames the benchmark needs")
    real = split_windows(ds, split, limit=s["dist_windows"])
    stitch = real[:: max(1, int(np.ceil(len(real) / s["stitch_windows"])))] if len(real) else real
    dist_ok = evaluator is not None and len(real) >= 4
    planned = 0
    if model is not None:
        planned = len(bench_windows) * len(TRANSITIONS) * s["samples"] + len(stitch)
        if dist_ok:
            per_set = len(real) + min(s["mm_conditions"], len(real)) * (s["samples"] - 1)
            planned += s["repeats"] * len(KEY_COUNTS) * per_set
    stats_split = "train" if source == "dataset" and len(ds.windows("train")) else "test"
    stats = position_stats(ds, stats_split, CONTEXT - 1, s["stats_windows"])
    result = {"inbetweening": {}, "distribution": {}, "physical": {}}
    seconds = {}
    with tqdm(total=max(planned, 1), desc="evaluate", unit="sample", disable=not progress) as bar:
        t = time.perf_counter()
        bench = inbetweening_benchmark(model, ds, bench_windows, stats, samples=s["samples"], config=config,
                                       generator=gen, examples=s["examples"], bar=bar, present=present)
        result["inbetweening"], examples = bench["inbetweening"], bench["examples"]
        result["physical"].update(bench["physical"])
        seconds["inbetweening"] = time.perf_counter() - t
        t = time.perf_counter()
        if dist_ok:
            _distribution(model, evaluator, ds, real, s, config, gen, bar, rng, result)
        else:
            why = "no evaluator given" if evaluator is None else f"only {len(real)} full-length test windows (need 4)"
            result["distribution"] = {"skipped": why}
        seconds["distribution"] = time.perf_counter() - t
        t = time.perf_counter()
        if len(stitch):
            _stitches(model, ds, stitch, config, gen, bar, result)
        seconds["stitches"] = time.perf_counter() - t
        bar.update(max(planned, 1) - bar.n)
    if stitching:  # the stitching benchmark at the clips' own frame rate (evaluation/stitching.py)
        t = time.perf_counter()
        result["stitching"] = benchmark_or_skip(
            model, data, split=split, pairs=stitch_pairs or (STITCH_QUICK_PAIRS if quick else STITCH_PAIRS),
            seed=seed, config=config, clips=stitch_clips, layout=ds.layout, evaluator=evaluator)
        seconds["stitching"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t0
    result["config"] = {
        "kinetween_version": __version__, "data": display_path(data),
        "data_hash": ds.meta.get("data_hash"), "source": source, "split": split,
        "retargeted": ds.meta.get("retargeted") or {},
        "windows_with_joints_left_out": 0 if present is None else int((~present).any(1).sum()),
        "model": None if model is None else {"window": model.window, "fps": model.fps, "info": model.info},
        "evaluator": None if evaluator is None else {"path": display_path(evaluator_path),
                                                     "validation": evaluator.info.get("validation")},
        "quick": quick, "seed": seed, "samples": s["samples"], "repeats": s["repeats"],
        "sampler": config.sampler, "num_inference_steps": config.num_inference_steps, "eta": config.eta,
        "noise_scale": config.noise_scale, "impute": config.impute,
        "blend_frames": config.blend_frames, "fps": ds.fps, "window": ds.window, "context_frames": CONTEXT,
        "transitions": list(TRANSITIONS), "key_counts": list(KEY_COUNTS), "benchmark_windows": len(bench_windows),
        "benchmark_stride": BENCH_STRIDE, "distribution_windows": len(real), "stitch_windows": len(stitch),
        "position_stats": ("the dataset's training split" if stats_split == "train" else
                           "the test clips themselves (no training split given)"),
        "units": "centimetres (metres and m/s in physical)", "seconds": seconds}
    result["examples"] = {"fps": ds.fps, "skeleton": skeleton_to_json(ds.skeleton), "layout": ds.layout.to_json(),
                          "items": examples}
    return _clean(result)
