"""Prepared training data: ``prepare`` turns folders of BVH clips into ``arrays.npz`` + ``meta.json``;
``load_dataset`` reads them back; ``draw_batch`` / ``iterate_windows`` cut batches of windows.

What is stored. Every clip is resampled to the target fps; with an integer ratio (30 -> 15) each frame phase is a
separate *sequence* (all phases for training, phase 0 only for validation and test). Per sequence frame we keep
the features in *world* coordinates, ``motion_to_features(m, layout, CanonicalFrame(0, 0))`` (F = 3 + 6 J_f:
trajectory-joint world position, its global 6D rotation, local 6D rotations of the other feature joints), and
the character's facing yaw (``features.facing_yaw``). Any window is then put into the canonical frame of any
of its frames by ``canonicalize_window``, a yaw rotation plus a translation: a pure function of stored arrays.

Arrays (``S`` sequences, ``N`` frames in all): ``features`` (N, F) float32, ``yaw`` (N,) float32 radians,
``sequence_offsets`` (S + 1,), ``sequence_clip`` (S,) index into ``meta["clips"]``, ``sequence_phase`` (S,), and
per split (train / val / test) ``windows_<split>`` (W, 3) rows of (sequence, start, length) and
``window_yaw_<split>`` (W,) a fixed rotation per window (zero unless ``paper_rotations``). Windows of a clip
shorter than ``window`` are kept whole, with their length; batches pad them (see ``draw_batch``).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
import zipfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from kinetween.data.bvh import atomic_write, load_bvh
from kinetween.data.features import (CanonicalFrame, FeatureLayout, Normalizer, _ops, facing_yaw, make_layout,
                                     motion_to_features, rotate_about_up)
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.skeleton import Skeleton
from kinetween.errors import BVHError, ConfigError, DatasetError

FORMAT_NAME = "kinetween-dataset"
FORMAT_VERSION = 1
SPLITS = ("train", "val", "test")
SPLIT_FRACTIONS = (0.8, 0.1, 0.1)


# --------------------------------------------------------------------------------------- canonicalisation

def _at_frame(x, ref):
    """x (..., T, C) at frame ``ref`` (an int, or one index per leading element) -> (..., C)."""
    if isinstance(ref, (int, np.integer)):
        return x[..., ref, :]
    lead = x.shape[:-2]
    if isinstance(x, torch.Tensor):
        idx = torch.as_tensor(ref, dtype=torch.long, device=x.device).expand(lead)
        return torch.gather(x, -2, idx[..., None, None].expand(*lead, 1, x.shape[-1]))[..., 0, :]
    idx = np.broadcast_to(np.asarray(ref, dtype=np.int64), lead)
    return np.take_along_axis(x, idx[..., None, None], axis=-2)[..., 0, :]


def canonicalize_window(features_world, yaw, reference_index, layout: FeatureLayout | None = None):
    """(..., T, F) world features -> (..., T, F) in the canonical frame of frame ``reference_index``.

    ``yaw`` (..., T) is the stored facing yaw; ``reference_index`` an int or a (...,) array/tensor of per-window
    indices. Equals ``motion_to_features(m, layout, canonical_frame(m, layout, r))``: the reference frame's
    trajectory position goes to the ground-plane origin and its facing to +Z. numpy or torch, same type out.
    """
    if layout is not None and features_world.shape[-1] != layout.feature_dim:
        raise DatasetError(f"canonicalize_window: {features_world.shape[-1]} features, layout has {layout.feature_dim}")
    origin = _at_frame(features_world[..., :3], reference_index)  # (..., 3)
    ref_yaw = _at_frame(yaw[..., None], reference_index)  # (..., 1)
    ground = origin * _like(np.array([1.0, 0.0, 1.0]), origin)  # the origin stays on the ground plane
    moved = _ops(features_world)[2]([features_world[..., :3] - ground[..., None, :], features_world[..., 3:]])
    return rotate_about_up(moved, yaw, -ref_yaw)[0]


def _like(a: np.ndarray, x):
    if isinstance(x, torch.Tensor):
        return torch.as_tensor(a, dtype=x.dtype, device=x.device)
    return a.astype(x.dtype)


# --------------------------------------------------------------------------------------- skeleton JSON

def skeleton_to_json(sk: Skeleton) -> dict:
    return {"names": list(sk.names), "parents": list(sk.parents), "offsets": sk.offsets.tolist(),
            "channels": [list(c) for c in sk.channels],
            "end_sites": {str(j): np.asarray(o, dtype=float).tolist() for j, o in sorted(sk.end_sites.items())}}


def skeleton_from_json(d: dict) -> Skeleton:
    return Skeleton(tuple(d["names"]), tuple(int(p) for p in d["parents"]), np.asarray(d["offsets"], dtype=np.float64),
                    tuple(tuple(c) for c in d["channels"]),
                    {int(j): np.asarray(o, dtype=np.float64) for j, o in d.get("end_sites", {}).items()})


# --------------------------------------------------------------------------------------- prepare

@dataclass
class PrepareSummary:
    """What ``prepare`` did; ``str()`` is a readable report."""

    out_dir: Path
    files: int
    fps: float
    window: int
    stride: int
    clips: dict[str, int]
    sequences: dict[str, int]
    minutes: dict[str, float]  # distinct motion (phase 0) kept per split
    windows: dict[str, int]
    dropped: list[str] = field(default_factory=list)  # "path (N frames)"
    refused: list[str] = field(default_factory=list)  # "path: reason"
    unreadable: list[str] = field(default_factory=list)  # BVHError one-liners
    min_frames: int = 0
    seconds: float = 0.0
    arrays_mb: float = 0.0
    data_hash: str = ""

    def __str__(self) -> str:
        lines = [f"prepared {self.out_dir} from {self.files} BVH files in {self.seconds:.1f} s: {self.fps:g} fps, "
                 f"windows of {self.window} frames (training stride {self.stride})",
                 f"  {'split':<6}{'clips':>7}{'sequences':>11}{'minutes':>9}{'windows':>9}"]
        for s in SPLITS:
            lines.append(f"  {s:<6}{self.clips[s]:>7}{self.sequences[s]:>11}{self.minutes[s]:>9.2f}{self.windows[s]:>9}")
        for what, items in ((f"dropped (shorter than {self.min_frames} frames)", self.dropped),
                            ("refused (skeleton differs from the majority)", self.refused),
                            ("unreadable", self.unreadable)):
            lines.append(f"  {what}: {len(items)}")
            lines += [f"    {item}" for item in items[:10]] + ([f"    ... and {len(items) - 10} more"] if len(items) > 10 else [])
        lines.append(f"  arrays.npz {self.arrays_mb:.1f} MB, sha256 {self.data_hash[:16]}")
        return "\n".join(lines)


def _read_clip(path: str):
    # Runs in a worker: return the error text, since BVHError does not survive pickling.
    # AMASS .npz clips all go on the neutral SMPL skeleton (betas ignored): one skeleton per dataset.
    from kinetween.data.amass import NeutralSkeletonWarning, load_amass
    from kinetween.errors import AMASSError

    try:
        if path.lower().endswith(".npz"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", NeutralSkeletonWarning)
                return load_amass(path), None
        return load_bvh(path), None
    except (BVHError, AMASSError) as err:
        return None, str(err)


class _Serial:
    """In-process stand-in for the pool (workers=1): no process start-up, easier to debug."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, fn, items, chunksize=1):
        return map(fn, items)


def _find_files(sources):
    """[(root index, relative posix path, path, named explicitly)], sorted within each source."""
    if isinstance(sources, (str, os.PathLike)):
        sources = [sources]
    found, seen, roots = [], set(), []
    for i, src in enumerate(map(Path, sources)):
        roots.append(str(src))
        if src.is_dir():
            # AMASS subject folders hold a shape.npz (betas and gender only) beside the motions.
            paths = sorted(p for p in src.rglob("*") if p.is_file() and (p.suffix.lower() == ".bvh" or (
                p.suffix.lower() == ".npz" and p.name != "shape.npz")))
            items = [(p, p.relative_to(src).as_posix(), False) for p in paths]
        elif src.is_file():
            items = [(src, src.name, True)]
        else:
            raise DatasetError(f"{src}: no such file or folder")
        for p, rel, explicit in items:
            if p.resolve() not in seen:
                seen.add(p.resolve())
                found.append((i, rel, p, explicit))
    return roots, found


def _comparable(motion, animated) -> Skeleton:
    """The skeleton with the translations actually used as offsets (position channels replace offsets in the
    shared data), and animated translations (the trajectory) zeroed, for ``Skeleton.same_layout``."""
    sk = motion.skeleton
    offsets = motion.local_positions[0].copy()
    offsets[animated] = 0.0
    return Skeleton(sk.names, sk.parents, offsets, sk.channels, sk.end_sites)


def _split_clips(n: int, seed: int) -> np.ndarray:
    """(n,) split index per clip (0 train, 1 val, 2 test): a seeded permutation; with >= 3 clips every split
    gets at least one (5 clips -> 3/1/1); with fewer, all clips are for training."""
    split = np.zeros(n, dtype=np.int64)
    if n >= 3:
        k = [max(1, int(np.floor(f * n + 0.5))) for f in SPLIT_FRACTIONS[1:]]
        perm = np.random.default_rng(seed).permutation(n)
        split[perm[:k[0]]], split[perm[k[0]:k[0] + k[1]]] = 1, 2
    return split


def _cut(length: int, window: int, stride: int, dense: bool, min_frames: int):
    """(start, length) windows of one sequence: every ``stride`` frames plus one flush with the end (dense), or
    back to back with a shorter last window if it has ``min_frames``. A short sequence is one short window."""
    if length <= window:
        return [(0, length)]
    if dense:
        starts = list(range(0, length - window + 1, stride))
        if starts[-1] != length - window:
            starts.append(length - window)
        return [(s, window) for s in starts]
    out = [(s, window) for s in range(0, length - window + 1, window)]
    rest = length - len(out) * window
    return out + ([(len(out) * window, rest)] if rest >= min_frames else [])


def _gather(arrays, rows, T, offsets=None):
    """Frame indices (B, T) of window rows (B, 3), edge-padded past each length, and the lengths (B,)."""
    seq, start, length = rows[:, 0], rows[:, 1] + (0 if offsets is None else offsets), np.minimum(rows[:, 2], T)
    steps = np.minimum(np.arange(T)[None, :], length[:, None] - 1)
    return arrays["sequence_offsets"][seq][:, None] + start[:, None] + steps, length


def data_hash(arrays: dict) -> str:
    """sha256 over the arrays' names, dtypes, shapes and bytes (np.savez's zip stamps times, so not the file)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _check_out_dir(out: Path):
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        try:
            ours = json.loads((out / "meta.json").read_text()).get("format") == FORMAT_NAME
        except (OSError, ValueError, AttributeError):
            ours = False
        if not ours:
            raise DatasetError(f"{out}: folder is not empty and is not a kinetween dataset; refusing to overwrite it")


def prepare(sources, out_dir, *, fps: float = 15.0, window: int = 75, stride: int | None = None, seed: int = 0,
            workers: int | None = None, min_frames: int | None = None, progress: bool = True,
            paper_rotations: int = 0) -> PrepareSummary:
    """Read every ``*.bvh`` under ``sources`` (folders, searched recursively, or files), resample to ``fps``,
    split 80/10/10 by clip with ``seed``, cut windows and write ``out_dir/arrays.npz`` and ``meta.json``.

    Unreadable files are skipped with a warning; clips whose skeleton differs from the majority's are refused
    (a differing file named explicitly in ``sources`` raises DatasetError); clips shorter than ``min_frames``
    (default window // 5, one second at the paper's 15 fps and 75 frames) at ``fps`` are dropped; shorter than ``window`` they are one short window. Training
    windows start every ``stride`` frames (default window // 8), validation and test windows do not overlap.
    Normalisation statistics come from the training windows canonicalised at their first frame (the training
    loop canonicalises at the first key frame, which is near the start). ``paper_rotations=k`` stores each
    training window k times with fixed random yaws, as the paper augments; off by default since
    ``canonicalize_window`` removes any global yaw.
    """
    t0 = time.perf_counter()
    if not fps > 0 or window < 2:
        raise ConfigError(f"prepare: need fps > 0 and window >= 2, got fps={fps}, window={window}")
    stride = max(1, window // 8) if stride is None else stride
    min_frames = max(2, window // 5) if min_frames is None else min_frames
    if stride < 1 or min_frames < 1 or paper_rotations < 0:
        raise ConfigError(f"prepare: stride, min_frames must be >= 1 and paper_rotations >= 0, got "
                          f"stride={stride}, min_frames={min_frames}, paper_rotations={paper_rotations}")
    out = Path(out_dir)
    _check_out_dir(out)
    roots, found = _find_files(sources)
    if not found:
        raise DatasetError(f"no .bvh or AMASS .npz files under {', '.join(roots)}")

    # Parse in parallel; results come back in file order, so everything after is deterministic.
    paths = [str(f[2]) for f in found]
    workers = min(workers or os.cpu_count() or 1, len(paths))
    with ProcessPoolExecutor(workers) if workers > 1 else _Serial() as pool:
        results = list(tqdm(pool.map(_read_clip, paths, chunksize=2), total=len(paths), desc="reading BVH",
                            unit="file", disable=not progress))
    unreadable = [err for _, err in results if err]
    if unreadable:
        warnings.warn(f"skipped {len(unreadable)} unreadable BVH file(s):\n  " + "\n  ".join(unreadable), stacklevel=2)
    clips = [(f, m) for f, (m, _) in zip(found, results) if m is not None]
    if not clips:
        raise DatasetError(f"none of the {len(found)} BVH files could be read")

    # The majority skeleton; translations that move in any clip (the trajectory) are not compared.
    animated = np.zeros(clips[0][1].skeleton.num_joints, dtype=bool)
    for _, m in clips:
        if m.skeleton.num_joints == len(animated) and m.num_frames > 1:
            animated |= np.ptp(m.local_positions, axis=0).max(axis=1) > 1e-6
    comparable = [_comparable(m, animated) if m.skeleton.num_joints == len(animated) else m.skeleton for _, m in clips]
    groups: list[list[int]] = []
    for i, sk in enumerate(comparable):
        group = next((g for g in groups if not comparable[g[0]].same_layout(sk)), None)
        group.append(i) if group is not None else groups.append([i])
    major = max(groups, key=len)
    refused = []
    for i in sorted(set(range(len(clips))) - set(major)):
        why = "; ".join(d for d in comparable[major[0]].same_layout(comparable[i]) if d) or "different layout"
        msg = f"{clips[i][0][2]}: skeleton differs from the majority of {len(major)} clips ({why})"
        if clips[i][0][3]:
            raise DatasetError(msg)
        refused.append(msg)
    if refused:
        warnings.warn(f"refused {len(refused)} clip(s):\n  " + "\n  ".join(refused), stacklevel=2)
    clips = [clips[i] for i in major]

    # Resample: every frame phase of an integer ratio is its own sequence.
    resampled, dropped = [], []
    for (root, rel, path, _), m in clips:
        ratio = m.fps / fps
        k = int(round(ratio)) if abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1 else 1
        phases = [m.resample(fps, phase) for phase in range(k)]
        if phases[0].num_frames < min_frames:
            dropped.append(f"{path} ({phases[0].num_frames} frames at {fps:g} fps)")
        else:
            resampled.append(({"root": root, "path": rel, "source_fps": m.fps, "source_frames": m.num_frames},
                              [p for p in phases if p.num_frames >= min_frames]))
    if not resampled:
        raise DatasetError(f"every clip is shorter than min_frames={min_frames} at {fps:g} fps")
    split_of = _split_clips(len(resampled), seed)
    layout = make_layout([seqs[0] for (_, seqs), s in zip(resampled, split_of) if s == 0])
    traj = layout.trajectory_joint

    feats, yaws, seq_clip, seq_phase, offsets = [], [], [], [], [0]
    windows = {s: [] for s in SPLITS}
    minutes = dict.fromkeys(SPLITS, 0.0)
    clip_count, seq_count = dict.fromkeys(SPLITS, 0), dict.fromkeys(SPLITS, 0)
    for c, ((info, seqs), s) in enumerate(zip(resampled, split_of)):
        name = SPLITS[s]
        info["split"] = name
        clip_count[name] += 1
        minutes[name] += seqs[0].num_frames / fps / 60.0
        for phase, seq in enumerate(seqs if s == 0 else seqs[:1]):
            feats.append(motion_to_features(seq, layout, CanonicalFrame(0.0, np.zeros(3))))
            g_rot, g_pos = forward_kinematics(seq.local_rotations, seq.local_positions, seq.skeleton.parents)
            yaws.append(facing_yaw(g_pos, g_rot[:, traj], layout).astype(np.float32))
            windows[name] += [(len(seq_clip), a, n) for a, n in _cut(seq.num_frames, window, stride, s == 0, min_frames)]
            seq_clip.append(c)
            seq_phase.append(phase)
            offsets.append(offsets[-1] + seq.num_frames)
            seq_count[name] += 1
    arrays = {"features": np.concatenate(feats), "yaw": np.concatenate(yaws),
              "sequence_offsets": np.asarray(offsets, dtype=np.int64),
              "sequence_clip": np.asarray(seq_clip, dtype=np.int64), "sequence_phase": np.asarray(seq_phase, np.int64)}
    for s in SPLITS:
        arrays[f"windows_{s}"] = np.asarray(windows[s], dtype=np.int64).reshape(-1, 3)
        arrays[f"window_yaw_{s}"] = np.zeros(len(windows[s]), dtype=np.float32)
    normalizer = _fit_normalizer(arrays, window)
    if paper_rotations:
        w = arrays["windows_train"]
        arrays["windows_train"] = np.repeat(w, paper_rotations, axis=0)
        rng = np.random.default_rng([seed, 1])
        arrays["window_yaw_train"] = rng.uniform(-np.pi, np.pi, len(w) * paper_rotations).astype(np.float32)

    digest = data_hash(arrays)
    counts = {"files": len(found), "unreadable": len(unreadable), "refused": len(refused), "dropped": len(dropped),
              "clips": clip_count, "sequences": seq_count, "windows": {s: len(arrays[f"windows_{s}"]) for s in SPLITS},
              "minutes": {s: round(v, 4) for s, v in minutes.items()}, "frames": int(offsets[-1])}
    meta = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "fps": fps, "window": window, "stride": stride,
            "min_frames": min_frames, "split_seed": seed, "split_fractions": list(SPLIT_FRACTIONS),
            "paper_rotations": paper_rotations, "stats_reference": "first frame of each training window",
            "roots": roots, "clips": [info for info, _ in resampled], "dropped": dropped, "refused": refused,
            "unreadable": unreadable, "skeleton": skeleton_to_json(clips[0][1].skeleton), "layout": layout.to_json(),
            "stats": normalizer.to_json(), "counts": counts, "data_hash": digest}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "arrays.npz", lambda f: np.savez(f, **arrays), mode="wb")
    atomic_write(out / "meta.json", lambda f: f.write(json.dumps(meta, indent=1)))
    return PrepareSummary(out, len(found), fps, window, stride, clip_count, seq_count, minutes, counts["windows"],
                          dropped, refused, unreadable, min_frames, time.perf_counter() - t0,
                          (out / "arrays.npz").stat().st_size / 1e6, digest)


def _fit_normalizer(arrays, window: int, chunk: int = 256) -> Normalizer:
    """Mean/std over the valid frames of the training windows, each canonicalised at its first frame."""
    rows = arrays["windows_train"]
    F = arrays["features"].shape[1]
    total, total_sq, count = np.zeros(F), np.zeros(F), 0
    for a in range(0, len(rows), chunk):
        idx, length = _gather(arrays, rows[a:a + chunk], window)
        x = canonicalize_window(arrays["features"][idx].astype(np.float64), arrays["yaw"][idx].astype(np.float64), 0)
        x = x[np.arange(window)[None, :] < length[:, None]]  # (frames, F) without padding
        total, total_sq, count = total + x.sum(0), total_sq + (x * x).sum(0), count + len(x)
    mean = total / count
    std = np.sqrt(np.maximum(total_sq / count - mean * mean, 0.0))
    return Normalizer.from_moments(mean, std)


# --------------------------------------------------------------------------------------- loading

@dataclass(frozen=True, eq=False)
class Dataset:
    """A prepared dataset: ``meta`` (meta.json), ``layout``, ``skeleton``, ``normalizer`` (training stats) and
    ``arrays`` (name -> numpy array, see the module docstring)."""

    meta: dict
    layout: FeatureLayout
    skeleton: Skeleton
    normalizer: Normalizer
    arrays: dict
    path: Path | None = None

    @property
    def fps(self) -> float:
        return float(self.meta["fps"])

    @property
    def window(self) -> int:
        return int(self.meta["window"])

    def windows(self, split: str) -> np.ndarray:
        """(W, 3) rows of (sequence, start, length)."""
        if split not in SPLITS:
            raise DatasetError(f"unknown split {split!r} (choose from {', '.join(SPLITS)})")
        return self.arrays[f"windows_{split}"]

    def sequence(self, i: int):
        """World features (T, F) and facing yaw (T,) of sequence ``i``."""
        a, b = self.arrays["sequence_offsets"][i:i + 2]
        return self.arrays["features"][a:b], self.arrays["yaw"][a:b]


_REQUIRED = ("features", "yaw", "sequence_offsets", "sequence_clip", "sequence_phase",
             *(f"{k}_{s}" for s in SPLITS for k in ("windows", "window_yaw")))


def load_dataset(path, verify: bool = True) -> Dataset:
    """Read a folder written by ``prepare``. Raises DatasetError naming the file that is missing, corrupt, of
    another format version, or (``verify``) whose arrays do not match the recorded hash."""
    path = Path(path)
    meta_path, arrays_path = path / "meta.json", path / "arrays.npz"
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise DatasetError(f"{meta_path}: missing (not a prepared dataset; run `kinetween prepare`)") from None
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise DatasetError(f"{meta_path}: cannot read: {err}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise DatasetError(f"{meta_path}: not a kinetween dataset")
    if meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{meta_path}: format_version {meta.get('format_version')!r}, this kinetween reads "
                           f"{FORMAT_VERSION}; prepare the dataset again")
    try:
        layout = FeatureLayout.from_json(meta["layout"])
        skeleton = skeleton_from_json(meta["skeleton"])
        normalizer = Normalizer.from_json(meta["stats"])
        int(meta["window"]), float(meta["fps"])
    except (KeyError, TypeError, ValueError) as err:
        raise DatasetError(f"{meta_path}: missing or bad entry: {err}") from None
    try:
        with np.load(arrays_path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise DatasetError(f"{arrays_path}: missing") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise DatasetError(f"{arrays_path}: corrupt: {err}") from None
    missing = [k for k in _REQUIRED if k not in arrays]
    if missing:
        raise DatasetError(f"{arrays_path}: missing arrays {missing}")
    if verify and data_hash(arrays) != meta.get("data_hash"):
        raise DatasetError(f"{arrays_path}: contents do not match the data_hash in {meta_path.name}")
    if arrays["features"].shape[1] != layout.feature_dim:
        raise DatasetError(f"{arrays_path}: {arrays['features'].shape[1]} features, layout says {layout.feature_dim}")
    return Dataset(meta, layout, skeleton, normalizer, arrays, path)


# --------------------------------------------------------------------------------------- batches

@dataclass
class Batch:
    """``features`` (B, T, F) world, un-normalised; ``yaw`` (B, T) facing; ``pad_mask`` (B, T) True on padding
    (padded frames repeat the last real frame, so they stay valid rotations); ``lengths`` (B,); ``index`` (B,)
    rows of ``dataset.windows(split)``."""

    features: torch.Tensor
    yaw: torch.Tensor
    pad_mask: torch.Tensor
    lengths: torch.Tensor
    index: torch.Tensor


def _batch(dataset: Dataset, split: str, rows: np.ndarray, T: int, offsets=None, extra_yaw=None) -> Batch:
    windows = dataset.windows(split)
    idx, length = _gather(dataset.arrays, windows[rows], T, offsets)
    angle = dataset.arrays[f"window_yaw_{split}"][rows].astype(np.float32)
    if extra_yaw is not None:
        angle = angle + extra_yaw
    feats, yaw = dataset.arrays["features"][idx], dataset.arrays["yaw"][idx]
    if np.any(angle):
        feats, yaw = rotate_about_up(feats, yaw, angle[:, None])
    return Batch(torch.from_numpy(np.ascontiguousarray(feats, dtype=np.float32)),
                 torch.from_numpy(np.ascontiguousarray(yaw, dtype=np.float32)),
                 torch.from_numpy(np.arange(T)[None, :] >= length[:, None]), torch.from_numpy(length.astype(np.int64)),
                 torch.from_numpy(np.asarray(rows, dtype=np.int64)))


def draw_batch(dataset: Dataset, split: str, batch_size: int, rng: np.random.Generator, window: int | None = None,
               random_yaw: bool = True, subset: np.ndarray | None = None) -> Batch:
    """``batch_size`` windows drawn uniformly with replacement, ``window`` frames long (default the dataset's;
    longer stored windows are cropped at a random offset, shorter ones padded).

    ``random_yaw`` turns each window about the vertical axis by a uniform random angle (on top of any stored
    ``paper_rotations`` yaw). Canonicalising at a frame of the window removes any such rotation exactly, so the
    augmentation only matters to a loop that uses world features or perturbs the reference facing.
    ``subset`` restricts the draw to those rows of ``dataset.windows(split)`` (a DDP rank's shard).
    """
    windows = dataset.windows(split)
    if len(windows) == 0:
        raise DatasetError(f"{dataset.path}: split {split!r} has no windows")
    T = window or dataset.window
    rows = rng.integers(0, len(windows), size=batch_size) if subset is None else rng.choice(subset, size=batch_size)
    spare = np.maximum(windows[rows, 2] - T, 0)
    offsets = (rng.random(batch_size) * (spare + 1)).astype(np.int64)
    extra = rng.uniform(-np.pi, np.pi, size=batch_size).astype(np.float32) if random_yaw else None
    return _batch(dataset, split, rows, T, offsets, extra)


def iterate_windows(dataset: Dataset, split: str, batch_size: int = 64, window: int | None = None):
    """Every window of ``split`` once, in stored order, as Batches (no random rotation; cropped at the start)."""
    n, T = len(dataset.windows(split)), window or dataset.window
    for a in range(0, n, batch_size):
        yield _batch(dataset, split, np.arange(a, min(a + batch_size, n)), T)
