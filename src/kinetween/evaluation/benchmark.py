"""The in-betweening benchmark (LaFAN1 protocol) as public functions: the windows of a split, the benchmark of a
model and of any baselines over them, and the validation benchmark that chooses checkpoints and settings.
``evaluate`` and every script under benchmarks/ build on these.

Windows: sub-windows of 10 + 30 + 1 frames every 20 frames of each window of a split (LaFAN1 cuts every 40 frames
at 30 fps); for T in 5, 15, 30 the keys are frames 0-9 and 10 + T, and only the T transition frames are scored,
re-centred on the last context frame. ``model`` is the mean over N samples (each scored on its own),
``model_best_of_n`` the best sample of each window by L2P. Baselines are a name -> ``fn(known, keyframe_mask)``
mapping passed in (``BASELINES`` by default), so a script scores its own beside them without patching anything.
Every method goes through ``sampling.inbetween.inbetween_windows``, the path a user's in-between takes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from kinetween.data.dataset import Dataset, iterate_windows
from kinetween.data.features import canonicalize_window, reference_frame, subtree_present
from kinetween.errors import DatasetError
from kinetween.evaluation import metrics as M
from kinetween.evaluation.canonical import ScoredMotion, canonicalize, position_stats
from kinetween.sampling.baselines import interpolation, zero_velocity
from kinetween.sampling.inbetween import SampleConfig, inbetween_windows

__all__ = ["CONTEXT", "TRANSITIONS", "BENCH_STRIDE", "UNIT_TO_M", "BASELINES", "split_windows", "benchmark_windows",
           "lafan_inputs", "random_key_masks", "score_transition", "scored_joints", "inbetweening_benchmark", "validation_benchmark",
           "scored_position_std", "generate_windows"]

CONTEXT = 10  # past frames given as keys (LaFAN1)
TRANSITIONS = (5, 15, 30)
BENCH_STRIDE = 20  # LaFAN1's 40 frames at 30 fps, at 15 fps
UNIT_TO_M = 0.01  # the data is in centimetres
VAL_STATS_WINDOWS = 256  # training windows behind the validation benchmark's L2P z-scoring (and l_p_scored's)
BASELINES = {"zero_velocity": zero_velocity, "interpolation": interpolation}


# --------------------------------------------------------------------------------------- windows

def split_windows(ds: Dataset, split: str = "test", *, length: int | None = None, stride: int | None = None,
                  limit: int | None = None, sources: list | None = None) -> torch.Tensor:
    """(N, length, F) pieces of the ``split`` windows that have at least ``length`` frames (None: the dataset's
    window), one every ``stride`` frames (None: one from each window's start), each canonical at its first frame;
    evenly thinned to ``limit``. ``sources``, when given, receives each piece's row of ``ds.windows(split)``."""
    crop = ds.window if length is None else int(length)
    pieces, rows = [], []
    for b in iterate_windows(ds, split, batch_size=64):
        x = canonicalize_window(b.features.double(), b.yaw.double(), 0)
        for i, n in enumerate(b.lengths.tolist()):
            if n >= crop:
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


def benchmark_windows(ds: Dataset, split: str = "test", limit: int | None = None,
                      sources: list | None = None) -> torch.Tensor:
    """The benchmark's (N, CONTEXT + max(TRANSITIONS) + 1, F) pieces of ``split``, one every BENCH_STRIDE frames."""
    L = CONTEXT + max(TRANSITIONS) + 1
    return split_windows(ds, split, length=L, stride=BENCH_STRIDE, limit=limit, sources=sources)


def scored_joints(ds: Dataset, split: str, rows) -> np.ndarray | None:
    """(N, J) bool, the joints scored in each window of ``rows`` (of ``ds.windows(split)``, e.g. the ``sources`` of
    ``benchmark_windows``): a joint the window's clip lacks (``Dataset.sequence_present``: a retargeted clip's
    absent body joints, holding a neutral pose) is left out, and so are the joints below it. None when every joint
    of every window counts (every dataset without absent joints): the scores are then computed as before."""
    if ds.sequence_present is None or not len(rows):
        return None
    present = ds.sequence_present[ds.windows(split)[np.asarray(rows, dtype=np.int64), 0]]
    out = subtree_present(present, ds.skeleton.parents, ds.layout.trajectory_joint)
    return None if out.all() else out


def random_key_masks(n: int, W: int, k: int, rng: np.random.Generator) -> torch.Tensor:
    """(n, W) bool: ``k`` distinct random key frames in each row."""
    mask = np.zeros((n, W), dtype=bool)
    for i in range(n):
        mask[i, rng.choice(W, size=k, replace=False)] = True
    return torch.from_numpy(mask)


def generate_windows(model, method, known, kmask, pad, cfg: SampleConfig, gen, bar=None, chunk: int = 64,
                     return_raw: bool = False):
    """known (N, W, F) canonical features, kmask / pad (N, W) -> (N, W, F) through ``inbetween_windows`` (the
    path of every ``kinetween inbetween`` window): ``method`` "model" or a baseline ``fn(known, kmask)``, in
    chunks that advance the progress ``bar``. ``return_raw``: (output, generation before the key overwrite)."""
    outs, raws = [], []
    for a in range(0, len(known), chunk):
        out, raw = inbetween_windows(model, known[a:a + chunk], kmask[a:a + chunk], pad[a:a + chunk], cfg, gen,
                                     method, return_raw=True)
        outs.append(out)
        raws.append(raw)
        if bar is not None and method == "model":
            bar.update(len(out))
    out, raw = torch.cat(outs), torch.cat(raws)
    return (out, raw) if return_raw else out


# --------------------------------------------------------------------------------------- scoring

def score_transition(pred: ScoredMotion, truth: ScoredMotion, frames, mean, std, present=None) -> dict:
    """L2Q, L2P (z-scored with ``mean``/``std`` (J, 3)), NPSS and the mean joint position error (``mpe``, in the
    data's units: cm; every axis alike, as a user measures it) of ``pred`` against ``truth`` on ``frames``.

    Over the moving joints: static ones add zeros to the L2 norms but would dilute NPSS's power weighting.
    ``present`` (B, J) bool (``scored_joints``; None: all): the joints left out of each window's scores (L2P and
    L2Q per frame norm only the others, NPSS and the mean error average only over the others)."""
    j = list(truth.moving)
    p, t = pred.frames(frames), truth.frames(frames)
    pq, tq, pp, tp = p.quats[:, :, j], t.quats[:, :, j], p.positions[:, :, j], t.positions[:, :, j]
    keep = None if present is None else np.asarray(present, dtype=bool)[:, j]  # (B, Jm)
    if keep is not None:  # the truth in place of the prediction: an absent joint adds nothing to a norm
        pq, pp = np.where(keep[:, None, :, None], pq, tq), np.where(keep[:, None, :, None], pp, tp)
    B, T, J, _ = pq.shape
    return {"l2q": M.l2q(pq, tq), "l2p": M.l2p(pp, tp, mean[j], std[j]),
            "npss": M.npss(pq.reshape(B, T, J * 4), tq.reshape(B, T, J * 4),
                           mask=None if keep is None else np.repeat(keep, 4, axis=1)),
            "mpe": M.mean_position_error(pp, tp, keep)}


def _window_l2p(scored: ScoredMotion, truth: ScoredMotion, b: int, frames, stats, present) -> float:
    """L2P of window ``b`` alone (to pick the best of n samples), its absent joints (``present``) left out."""
    p, t = scored.positions[b:b + 1, frames], truth.positions[b:b + 1, frames]
    if present is not None:
        p = np.where(np.asarray(present[b], dtype=bool)[None, None, :, None], p, t)
    return M.l2p(p, t, *stats)


def lafan_inputs(windows: torch.Tensor, T: int, W: int):
    """The LaFAN1 set-up of a gap of ``T`` frames on benchmark ``windows`` (N, >= CONTEXT + T + 1, F) in a model
    window of ``W`` frames: (known (N, W, F), edge-padded past the target; keyframe mask (W,): the CONTEXT past frames
    and the target; padding mask (W,): the frames after the target)."""
    L = CONTEXT + T + 1
    known = torch.cat([windows[:, :L], windows[:, L - 1:L].expand(-1, W - L, -1)], dim=1)
    kmask = torch.zeros(W, dtype=torch.bool)
    kmask[:CONTEXT], kmask[L - 1] = True, True
    return known, kmask, torch.arange(W) >= L


def inbetweening_benchmark(model, ds: Dataset, windows: torch.Tensor, stats, *, samples: int = 1,
                           config: SampleConfig = SampleConfig(), generator: torch.Generator | None = None,
                           baselines: dict | None = None, examples: int = 0, bar=None, present=None) -> dict:
    """Score ``baselines`` (name -> ``fn(known, keyframe_mask)``; None: ``BASELINES``) and ``model`` (None: the
    baselines only; ``samples`` each) on ``windows`` (``benchmark_windows``), L2P z-scored with ``stats`` (the
    (J, 3) mean and std of ``canonical.position_stats``). Returns {"inbetweening": {method: {T: scores}},
    "physical": {...}, "examples": [...]} (``examples`` windows of the longest transition, for the report).
    ``present`` (N, J) bool (``scored_joints``; None: every joint): joints left out of each window's scores."""
    lay, sk = ds.layout, ds.skeleton
    baselines = BASELINES if baselines is None else baselines
    generator = generator if generator is not None else torch.Generator().manual_seed(0)
    methods = list(baselines) + (["model", "model_best_of_n"] if model is not None else [])
    bench = {m: {} for m in methods}
    kf_err, pops, shown = {}, {}, []
    for T in TRANSITIONS:
        L = CONTEXT + T + 1
        W = max(L, model.window if model is not None else ds.window)
        known, kmask, pad = lafan_inputs(windows, T, W)
        frame = reference_frame(windows[:, :L], lay, sk.parents, CONTEXT - 1)
        truth = canonicalize(windows[:, :L], lay, sk, frame=frame)
        tr = slice(CONTEXT, CONTEXT + T)
        outs = {}
        B = len(windows)
        for name, fn in baselines.items():
            outs[name] = generate_windows(None, fn, known, kmask.expand(B, W), pad.expand(B, W), config, generator)
            bench[name][str(T)] = score_transition(canonicalize(outs[name][:, :L], lay, sk, frame=frame), truth, tr,
                                                   *stats, present)
        if model is not None:
            N = samples
            rep = lambda x: x.repeat(N, *([1] * (x.dim() - 1)))  # noqa: E731  sample-major rows
            post, pre = generate_windows(model, "model", rep(known), kmask.expand(N * B, W), pad.expand(N * B, W),
                                         config, generator, bar, return_raw=True)
            scored = [canonicalize(post[i * B:(i + 1) * B, :L], lay, sk, frame=frame) for i in range(N)]
            per = [score_transition(sc, truth, tr, *stats, present) for sc in scored]
            bench["model"][str(T)] = {k: float(np.mean([p[k] for p in per])) for k in per[0]}
            l2p_each = np.array([[_window_l2p(sc, truth, b, tr, stats, present) for b in range(B)]
                                 for sc in scored])  # (N, B)
            best = l2p_each.argmin(0)
            pick = ScoredMotion(np.stack([scored[n].positions[b] for b, n in enumerate(best)]),
                                np.stack([scored[n].quats[b] for b, n in enumerate(best)]), truth.moving)
            bench["model_best_of_n"][str(T)] = score_transition(pick, truth, tr, *stats, present)
            pre_s = canonicalize(pre[:B, :L], lay, sk, frame=frame)
            keys = np.broadcast_to(kmask[:L].numpy(), (B, L))  # the pop at the last context frame
            kf_err[f"lafan_{T}"] = M.keyframe_error(pre_s.body_positions, truth.body_positions, keys, UNIT_TO_M)
            outs["model"] = post
            scored_pop = [("real", truth), ("model", scored[0])]
            if "interpolation" in outs:
                scored_pop.insert(1, ("interpolation", canonicalize(outs["interpolation"][:, :L], lay, sk,
                                                                    frame=frame)))
            for name, sc in scored_pop:
                pops.setdefault(name, {})[str(T)] = M.velocity_pop(sc.body_positions, keys, UNIT_TO_M, ds.fps)
        if T == max(TRANSITIONS):
            for i in range(min(examples, len(windows))):
                shown.append({"label": f"benchmark window {i}, transition {T}",
                              "keyframes": list(range(CONTEXT)) + [L - 1],
                              "motions": {"truth": windows[i, :L]} | {k: v[i, :L] for k, v in outs.items()}})
    physical = {}
    if pops:
        physical["lafan_velocity_pop_mps"] = pops
    if kf_err:
        physical["keyframe_error_m"] = {"model": kf_err}
    return {"inbetweening": bench, "physical": physical, "examples": shown}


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
    if not len(dataset.windows(split)):
        split = "train"
    limit = windows or model.config.train.val_windows
    rows = []
    w = benchmark_windows(dataset, split, limit, sources=rows)
    if len(w) == 0:
        L = CONTEXT + max(TRANSITIONS) + 1
        raise DatasetError(f"{dataset.path}: no {split} window has the {L} frames the validation benchmark needs")
    result = inbetweening_benchmark(model, dataset, w, _val_stats(dataset), config=config,
                                    generator=torch.Generator().manual_seed(seed),
                                    present=scored_joints(dataset, split, rows))
    b, pops = result["inbetweening"], result["physical"]["lafan_velocity_pop_mps"]
    out = {f"ratio_{T}": b["model"][str(T)]["l2p"] / b["interpolation"][str(T)]["l2p"] for T in TRANSITIONS}
    out |= {f"mpe_ratio_{T}": b["model"][str(T)]["mpe"] / b["interpolation"][str(T)]["mpe"] for T in TRANSITIONS}
    out["pop"] = float(np.mean([pops["model"][str(T)] / max(pops["real"][str(T)], 1e-6) for T in TRANSITIONS]))
    out["pop_keys"] = _random_key_pop(model, dataset, split, limit, seed, config)
    penalty = max(0.0, out["pop"] - 1.5) + (max(0.0, out["pop_keys"] - 1.5) if np.isfinite(out["pop_keys"]) else 0.0)
    out["score"] = float(np.mean([out[f"ratio_{T}"] for T in TRANSITIONS]) + 0.1 * penalty)
    return out


def _random_key_pop(model, dataset: Dataset, split: str, windows: int, seed: int, config: SampleConfig) -> float:
    """The model's velocity pop at 10 random key poses of whole ``split`` windows (keys imposed without a blend)
    over real motion's (NaN when no window is long enough)."""
    W = model.window
    real = split_windows(dataset, split, length=W, limit=windows)
    if len(real) == 0:
        return float("nan")
    kmask = random_key_masks(len(real), W, min(10, W), np.random.default_rng(seed))
    post = generate_windows(model, "model", real, kmask, torch.zeros_like(kmask),
                            dataclasses.replace(config, blend_frames=0), torch.Generator().manual_seed(seed))
    lay, sk = dataset.layout, dataset.skeleton
    frame = reference_frame(real, lay, sk.parents, 0)
    pop = [M.velocity_pop(canonicalize(x, lay, sk, frame=frame).body_positions, kmask.numpy(), UNIT_TO_M, dataset.fps)
           for x in (post, real)]
    return float(pop[0] / max(pop[1], 1e-6))
