"""``evaluate``: the in-betweening benchmark (LaFAN1 protocol), the distribution metrics of the paper's table 1 and
physical measures, for the baselines and (when given) a model, on a prepared dataset's test split or a folder of
BVH clips. Everything is scored through ``canonical.canonicalize``; see docs/reference.md section 3.

In-betweening: sub-windows of 10 + 30 + 1 frames every 20 frames of each test window (LaFAN1 cuts every 40 frames
at 30 fps); for T in 5, 15, 30 the keys are frames 0-9 and 10 + T, and only the T transition frames are scored,
re-centred on the last context frame. ``model`` is the mean over N samples (each scored on its own),
``model_best_of_n`` the best sample of each window by L2P.
Distribution: each full-length test window is a condition with |c| random key frames; the generated windows and
the real ones (canonical at frame 0) are embedded by the evaluator. Each repeat splits the real windows into two
random disjoint halves A and B: ``real`` FID is FID(A, B), a method's FID is FID(generated from A's keys, B), so
both compare sets of the same sizes and the Real row is what a perfect generator would score (FID is biased
upwards for small sets). Diversity: 300 pairs of all generated windows; Multimodality: several samples of a
subset of conditions. Mean and 95% interval over repeats, each with fresh splits, keys and samples.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

import kinetween
from kinetween.data.bvh import load_bvh
from kinetween.data.dataset import Dataset, iterate_windows, load_dataset
from kinetween.data.features import (WORLD, canonicalize_window, facing_yaw, motion_to_features, reference_frame,
                                     to_frame)
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.skeleton import skeleton_to_json
from kinetween.errors import ConfigError, DatasetError
from kinetween.evaluation import metrics as M
from kinetween.evaluation.canonical import ScoredMotion, canonicalize, position_stats
from kinetween.evaluation.evaluator import load_evaluator
from kinetween.evaluation.stitching import PAIRS as STITCH_PAIRS, benchmark_or_skip
from kinetween.fileio import display_path
from kinetween.sampling.baselines import interpolation, zero_velocity
from kinetween.sampling.inbetween import SampleConfig, check_skeleton, generate, impose_keys

__all__ = ["evaluate", "DEFAULT_EVALUATOR", "load_test_data", "score_transition", "CONTEXT", "TRANSITIONS",
           "KEY_COUNTS"]

CONTEXT = 10  # past frames given as keys (LaFAN1)
TRANSITIONS = (5, 15, 30)
KEY_COUNTS = (10, 20)  # |c| of the paper's table 1
BENCH_STRIDE = 20  # LaFAN1's 40 frames at 30 fps, at 15 fps
UNIT_TO_M = 0.01  # the data is in centimetres
VAL_STATS_WINDOWS = 256  # training windows behind the validation benchmark's L2P z-scoring (and l_p_scored's)
FULL = dict(samples=10, repeats=20, bench_windows=None, dist_windows=None, mm_conditions=20, stitch_windows=64,
            stats_windows=1024, examples=3)
QUICK = dict(samples=3, repeats=3, bench_windows=8, dist_windows=16, mm_conditions=4, stitch_windows=8,
             stats_windows=64, examples=1)
BASELINES = {"zero_velocity": zero_velocity, "interpolation": interpolation}
STITCH_QUICK_PAIRS = 4  # pairs of the stitching benchmark with --quick (full: STITCH_PAIRS)
DEFAULT_EVALUATOR = Path(kinetween.__file__).parent / "assets" / "evaluator"  # shipped package data


# --------------------------------------------------------------------------------------- test data

def load_test_data(data, conventions) -> tuple[Dataset, str]:
    """A prepared dataset, or a folder (or file) of BVH clips prepared in memory with ``conventions``' (a model or
    an evaluator) layout, fps and window, every clip a test clip. Returns (dataset, "dataset" | "bvh")."""
    path = Path(data)
    if (path / "meta.json").is_file():
        return load_dataset(path), "dataset"
    files = sorted(p for p in path.rglob("*") if p.suffix.lower() == ".bvh") if path.is_dir() else [path]
    if not path.exists() or not files or not files[0].is_file():
        raise DatasetError(f"{path}: neither a prepared dataset (meta.json) nor a folder of .bvh files")
    c = conventions
    window, min_frames = int(c.window), max(2, int(c.window) // 3)
    feats, yaws, offsets, rows = [], [], [0], []
    for f in files:
        m = load_bvh(f)
        if hasattr(c, "denoiser"):
            check_skeleton(c, m, str(f))
        elif m.skeleton.names != c.skeleton.names or m.skeleton.parents != c.skeleton.parents:
            raise DatasetError(f"{f}: skeleton does not match the evaluator's")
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
    if not rows:
        raise DatasetError(f"{path}: no clip has {min_frames} frames at {c.fps:g} fps")
    w = np.asarray(rows, dtype=np.int64)
    arrays = {"features": np.concatenate(feats), "yaw": np.concatenate(yaws),
              "sequence_offsets": np.asarray(offsets, dtype=np.int64)}
    for split in ("train", "val", "test"):  # every clip is a test clip; "train" only feeds the L2P statistics
        arrays[f"windows_{split}"] = w if split != "val" else w[:0]
        arrays[f"window_yaw_{split}"] = np.zeros(len(arrays[f"windows_{split}"]), dtype=np.float32)
    meta = {"fps": float(c.fps), "window": window, "source": str(path), "files": len(files)}
    return Dataset(meta, c.layout, c.skeleton, c.normalizer, arrays, path), "bvh"


def _check_compatible(ds: Dataset, other, what: str) -> None:
    if other is None:
        return
    a, b = other.layout, ds.layout
    if (a.feature_joints != b.feature_joints or a.trajectory_joint != b.trajectory_joint
            or abs(float(other.fps) - ds.fps) > 1e-6 or int(other.window) != ds.window):
        raise ConfigError(f"{what} was trained on {len(other.layout.feature_joints)} feature joints at "
                          f"{float(other.fps):g} fps, {other.window}-frame windows; the test data has "
                          f"{len(ds.layout.feature_joints)} at {ds.fps:g} fps, {ds.window}-frame windows")


def _windows(ds: Dataset, min_length: int, crop: int, stride: int | None, limit: int | None, split: str = "test",
             sources: list | None = None):
    """Test windows of at least ``min_length`` frames, cut into ``crop``-frame pieces every ``stride`` frames
    (None: one piece from the start), canonical at their first frame; evenly thinned to ``limit``. -> (N, crop, F).
    ``sources``, when given, receives each piece's row of ``ds.windows(split)``, in the same order."""
    pieces, rows = [], []
    for b in iterate_windows(ds, split, batch_size=64):
        x = canonicalize_window(b.features.double(), b.yaw.double(), 0)
        for i, n in enumerate(b.lengths.tolist()):
            if n >= min_length:
                for s in (range(0, n - crop + 1, stride) if stride else [0]):
                    pieces.append(canonicalize_window(b.features[i, s:s + crop].double(),
                                                      b.yaw[i, s:s + crop].double(), 0) if s else x[i, :crop])
                    rows.append(int(b.index[i]))
    if limit is not None and len(pieces) > limit:
        keep = [int(k) for k in np.linspace(0, len(pieces) - 1, limit).round()]
        pieces, rows = [pieces[k] for k in keep], [rows[k] for k in keep]
    if sources is not None:
        sources.extend(rows)
    return torch.stack(pieces).float() if pieces else torch.zeros(0, crop, ds.layout.feature_dim)


# --------------------------------------------------------------------------------------- generation

def _generate(model, method: str, known, kmask, pad, cfg: SampleConfig, gen, bar, chunk: int = 64):
    """known (N, W, F) canonical features, kmask / pad (N, W) -> (N, W, F) before any overwrite of the keys,
    through ``sampling.inbetween.generate``: the call every ``kinetween inbetween`` window goes through."""
    if method in BASELINES:
        return BASELINES[method](known, kmask)
    out = []
    for a in range(0, len(known), chunk):
        out.append(generate(model, known[a:a + chunk], kmask[a:a + chunk], pad[a:a + chunk], cfg, gen))
        bar.update(len(out[-1]))
    return torch.cat(out)


def _frame0(x, layout, parents):
    """Re-canonicalise (N, W, F) at frame 0 (the evaluator's convention)."""
    f = reference_frame(x, layout, parents, 0)
    return to_frame(x.double(), f).float()


# --------------------------------------------------------------------------------------- scoring

def score_transition(pred: ScoredMotion, truth: ScoredMotion, frames, mean, std) -> dict:
    """L2Q, L2P (z-scored with ``mean``/``std`` (J, 3)), NPSS and the mean joint position error (``mpe``, in the
    data's units: cm; every axis alike, as a user measures it) of ``pred`` against ``truth`` on ``frames``.

    Over the moving joints: static ones add zeros to the L2 norms but would dilute NPSS's power weighting."""
    j = list(truth.moving)
    p, t = pred.frames(frames), truth.frames(frames)
    pq, tq = p.quats[:, :, j], t.quats[:, :, j]
    B, T, J, _ = pq.shape
    return {"l2q": M.l2q(pq, tq), "l2p": M.l2p(p.positions[:, :, j], t.positions[:, :, j], mean[j], std[j]),
            "npss": M.npss(pq.reshape(B, T, J * 4), tq.reshape(B, T, J * 4)),
            "mpe": M.mean_position_error(p.positions[:, :, j], t.positions[:, :, j])}


def _ci(values) -> dict:
    m, h = M.mean_and_ci95(values)
    return {"mean": m, "ci95": h}


def _benchmark(model, ds, windows, stats, s, cfg, gen, bar, result, examples):
    lay, sk = ds.layout, ds.skeleton
    methods = list(BASELINES) + (["model", "model_best_of_n"] if model is not None else [])
    bench = {m: {} for m in methods}
    kf_err, pops = {}, {}
    for T in TRANSITIONS:
        L = CONTEXT + T + 1
        W = max(L, model.window if model is not None else ds.window)
        known = torch.cat([windows[:, :L], windows[:, L - 1:L].expand(-1, W - L, -1)], dim=1)  # edge-pad
        kmask = torch.zeros(W, dtype=torch.bool)
        kmask[:CONTEXT], kmask[L - 1] = True, True
        pad = torch.arange(W) >= L
        frame = reference_frame(windows[:, :L], lay, sk.parents, CONTEXT - 1)
        truth = canonicalize(windows[:, :L], lay, sk, frame=frame)
        tr = slice(CONTEXT, CONTEXT + T)
        outs = {}
        for name in BASELINES:
            pred = BASELINES[name](known, kmask.expand(len(known), W))
            outs[name] = pred
            bench[name][str(T)] = score_transition(canonicalize(pred[:, :L], lay, sk, frame=frame), truth, tr, *stats)
        if model is not None:
            N, B = s["samples"], len(windows)
            rep = lambda x: x.repeat(N, *([1] * (x.dim() - 1)))  # noqa: E731  sample-major rows
            pre = _generate(model, "model", rep(known), kmask.expand(N * B, W), pad.expand(N * B, W), cfg, gen, bar)
            post = impose_keys(pre, rep(known), kmask, cfg.blend_frames)
            scored = [canonicalize(post[i * B:(i + 1) * B, :L], lay, sk, frame=frame) for i in range(N)]
            per = [score_transition(sc, truth, tr, *stats) for sc in scored]
            bench["model"][str(T)] = {k: float(np.mean([p[k] for p in per])) for k in per[0]}
            l2p_each = np.array([[M.l2p(sc.positions[b:b + 1, tr], truth.positions[b:b + 1, tr], *stats)
                                  for b in range(B)] for sc in scored])  # (N, B)
            best = l2p_each.argmin(0)
            pick = ScoredMotion(np.stack([scored[n].positions[b] for b, n in enumerate(best)]),
                                np.stack([scored[n].quats[b] for b, n in enumerate(best)]), truth.moving)
            bench["model_best_of_n"][str(T)] = score_transition(pick, truth, tr, *stats)
            pre_s = canonicalize(pre[:B, :L], lay, sk, frame=frame)
            kf_err[f"lafan_{T}"] = M.keyframe_error(pre_s.body_positions, truth.body_positions,
                                                    np.broadcast_to(kmask[:L].numpy(), (B, L)), UNIT_TO_M)
            outs["model"] = post
            keys = np.broadcast_to(kmask[:L].numpy(), (B, L))  # the pop at the last context frame
            for name, sc in (("real", truth), ("interpolation", canonicalize(outs["interpolation"][:, :L], lay, sk,
                                                                             frame=frame)), ("model", scored[0])):
                pops.setdefault(name, {})[str(T)] = M.velocity_pop(sc.body_positions, keys, UNIT_TO_M, ds.fps)
        if T == max(TRANSITIONS):
            for i in range(min(s["examples"], len(windows))):
                examples.append({"label": f"benchmark window {i}, transition {T}",
                                 "keyframes": list(range(CONTEXT)) + [L - 1],
                                 "motions": {"truth": windows[i, :L]} | {k: v[i, :L] for k, v in outs.items()}})
    result["inbetweening"] = bench
    if pops:
        result["physical"]["lafan_velocity_pop_mps"] = pops
    if kf_err:
        result["physical"]["keyframe_error_m"] = {"model": kf_err}


def _random_masks(n: int, W: int, k: int, rng) -> torch.Tensor:
    mask = np.zeros((n, W), dtype=bool)
    for i in range(n):
        mask[i, rng.choice(W, size=k, replace=False)] = True
    return torch.from_numpy(mask)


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
            kmask = _random_masks(N, W, min(k, W), rng)
            mm_idx = rng.choice(N, size=min(s["mm_conditions"], N), replace=False)
            extra = np.repeat(mm_idx, s["samples"] - 1)
            idx = torch.from_numpy(np.concatenate([np.arange(N), extra]))
            known, km = real[idx], kmask[idx]
            for m in methods:
                pre = _generate(model, m, known, km, torch.zeros_like(km), cfg, gen, bar)
                post = impose_keys(pre, known, km, cfg.blend_frames)
                emb = evaluator.embed_features(_frame0(post, lay, parents))
                row = rows[m][str(k)]
                row["fid"].append(M.fid(emb[part_a], emb_real[part_b]))  # same sizes as the Real row
                row["diversity"].append(M.diversity(emb[:N], 300, rng))
                if m == "model" and s["samples"] >= 2:
                    groups = np.stack([np.concatenate([emb[i:i + 1], emb[N:][extra == i]]) for i in mm_idx])
                    row["multimodality"].append(M.multimodality(groups, 10, rng))
                if r == 0:
                    _physical_random(phys, m, k, pre[:N], real[:N], kmask, cfg, real_s, skate, ds)
    out = {"real": {key: _ci(v) for key, v in rows["real"].items()}}
    for m in methods:
        out[m] = {k: {key: (_ci(v) if v else None) for key, v in d.items()} for k, d in rows[m].items()}
    out["sizes"] = {"real_windows": N, "half": half, "mm_conditions": int(min(s["mm_conditions"], N)),
                    "samples_per_condition": s["samples"], "repeats": s["repeats"]}
    result["distribution"] = out


def _physical_random(phys, method, k, pre, real, kmask, cfg, real_s, skate, ds):
    """Keyframe error (before the overwrite), velocity pop (after it, without and with a 2-frame blend) and foot
    skating of one method's generations with |c| = k random keys, all in the real windows' frame."""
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
    phys["foot_skating"].setdefault(method, {})[str(k)] = skate(sc(impose_keys(pre, real, kmask, cfg.blend_frames)))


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
    out = {"real": jerk(real), "interpolation": jerk(interpolation(real, kmask.expand(N, W)))}
    if model is not None:
        pre = _generate(model, "model", real, kmask.expand(N, W), torch.zeros(N, W, dtype=torch.bool), cfg, gen, bar)
        out["model"] = jerk(impose_keys(pre, real, kmask, cfg.blend_frames))
        out["model_blend2"] = jerk(impose_keys(pre, real, kmask, 2))
    out["seams"], out["windows"] = seams, N
    result["physical"]["seam_jerk"] = out


# --------------------------------------------------------------------------------------- validation

_STATS: dict = {}


def _val_stats(dataset: Dataset):
    """The validation benchmark's L2P z-scoring, (J, 3) mean and std, computed once per dataset."""
    key = (id(dataset), dataset.meta.get("data_hash"))
    if key not in _STATS:
        _STATS[key] = position_stats(dataset, "train", CONTEXT - 1, VAL_STATS_WINDOWS)
    return _STATS[key]


def scored_position_std(dataset: Dataset) -> np.ndarray:
    """(J, 3) std of the training windows' positions that the validation benchmark's L2P z-scores with (static
    joints 1e-3): what ``train.losses.l_p_scored`` weighs position errors by."""
    return _val_stats(dataset)[1]


def validation_benchmark(model, dataset: Dataset, split: str = "val", windows: int | None = None, seed: int = 0,
                         config: SampleConfig = SampleConfig()) -> dict:
    """The LaFAN1 benchmark on ``split`` with one sample per window at the default sampler, for choosing
    checkpoints and settings: {"score", "ratio_5", "ratio_15", "ratio_30", "mpe_ratio_5", ..., "pop", "pop_keys"}
    where ratio_T is the model's L2P over interpolation's, mpe_ratio_T the same for the mean joint position error
    (reported, not scored), pop the model's velocity pop at the last context frame over real motion's,
    pop_keys the same at 10 random key poses of whole windows (the report's |c| = 10 pop), and
    score = mean ratio + 0.1 * (max(0, pop - 1.5) + max(0, pop_keys - 1.5)) (a pop within 1.5x real motion's
    costs nothing)."""
    L = CONTEXT + max(TRANSITIONS) + 1
    if not len(dataset.windows(split)):
        split = "train"
    w = _windows(dataset, L, L, BENCH_STRIDE, windows or model.config.train.val_windows, split)
    if len(w) == 0:
        raise DatasetError(f"{dataset.path}: no {split} window has the {L} frames the validation benchmark needs")
    result = {"physical": {}}
    with tqdm(disable=True) as bar:
        _benchmark(model, dataset, w, _val_stats(dataset), dict(QUICK, samples=1, examples=0), config,
                   torch.Generator().manual_seed(seed), bar, result, [])
    b, pops = result["inbetweening"], result["physical"]["lafan_velocity_pop_mps"]
    out = {f"ratio_{T}": b["model"][str(T)]["l2p"] / b["interpolation"][str(T)]["l2p"] for T in TRANSITIONS}
    out |= {f"mpe_ratio_{T}": b["model"][str(T)]["mpe"] / b["interpolation"][str(T)]["mpe"] for T in TRANSITIONS}
    out["pop"] = float(np.mean([pops["model"][str(T)] / max(pops["real"][str(T)], 1e-6) for T in TRANSITIONS]))
    out["pop_keys"] = _random_key_pop(model, dataset, split, windows or model.config.train.val_windows, seed, config)
    penalty = max(0.0, out["pop"] - 1.5) + (max(0.0, out["pop_keys"] - 1.5) if np.isfinite(out["pop_keys"]) else 0.0)
    out["score"] = float(np.mean([out[f"ratio_{T}"] for T in TRANSITIONS]) + 0.1 * penalty)
    return out


def _random_key_pop(model, dataset: Dataset, split: str, windows: int, seed: int, config: SampleConfig) -> float:
    """The model's velocity pop at 10 random key poses of whole ``split`` windows over real motion's (NaN when no
    window is long enough)."""
    W = model.window
    real = _windows(dataset, W, W, None, windows, split)
    if len(real) == 0:
        return float("nan")
    kmask = _random_masks(len(real), W, min(10, W), np.random.default_rng(seed))
    with tqdm(disable=True) as bar:
        pre = _generate(model, "model", real, kmask, torch.zeros_like(kmask), config,
                        torch.Generator().manual_seed(seed), bar)
    lay, sk = dataset.layout, dataset.skeleton
    frame = reference_frame(real, lay, sk.parents, 0)
    pop = [M.velocity_pop(canonicalize(x, lay, sk, frame=frame).body_positions, kmask.numpy(), UNIT_TO_M, dataset.fps)
           for x in (impose_keys(pre, real, kmask, 0), real)]
    return float(pop[0] / max(pop[1], 1e-6))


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
    L = CONTEXT + max(TRANSITIONS) + 1
    bench_windows = _windows(ds, L, L, BENCH_STRIDE, s["bench_windows"], split)
    if len(bench_windows) == 0:
        raise DatasetError(f"{data}: no test window has the {L} frames the benchmark needs")
    real = _windows(ds, ds.window, ds.window, None, s["dist_windows"], split)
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
    examples: list = []
    seconds = {}
    with tqdm(total=max(planned, 1), desc="evaluate", unit="sample", disable=not progress) as bar:
        t = time.perf_counter()
        _benchmark(model, ds, bench_windows, stats, s, config, gen, bar, result, examples)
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
        "kinetween_version": kinetween.__version__, "data": display_path(data),
        "data_hash": ds.meta.get("data_hash"), "source": source, "split": split,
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
