"""Prepared training data: ``prepare`` (``kinetween.data.prepare``) turns folders of BVH clips into ``arrays.npz``
+ ``meta.json``; ``load_dataset`` reads them back; ``draw_batch`` / ``iterate_windows`` cut batches of windows.

What is stored. Every clip is resampled to the target fps; with an integer ratio (30 -> 15) each frame phase is a
separate *sequence* (all phases for training, phase 0 only for validation and test). Per sequence frame we keep
the features in *world* coordinates, ``motion_to_features(m, layout, CanonicalFrame(0, 0))`` (F = 3 + 6 J_f:
trajectory-joint world position, its global 6D rotation, local 6D rotations of the other feature joints), and
the character's facing yaw (``features.facing_yaw``). Any window is then put into the canonical frame of any
of its frames by ``features.canonicalize_window``, a yaw rotation plus a translation: a pure function of stored
arrays.

Arrays (``S`` sequences, ``N`` frames in all): ``features`` (N, F) float32, ``yaw`` (N,) float32 radians,
``sequence_offsets`` (S + 1,), ``sequence_clip`` (S,) index into ``meta["clips"]``, ``sequence_phase`` (S,), and
per split (train / val / test) ``windows_<split>`` (W, 3) rows of (sequence, start, length) and
``window_yaw_<split>`` (W,) a fixed rotation per window (zero unless ``paper_rotations``). Windows of a clip
shorter than ``window`` are kept whole, with their length; batches pad them (see ``draw_batch``).

Joints a clip lacks. A clip retargeted from another rig (``data.prepare``) names in its meta.json entry the body
joints that rig has no joint for (``absent_joints``: toes, hands); they hold the body's reference pose, not motion.
``load_dataset`` turns that into ``Dataset.sequence_present`` (S, J) bool, and every ``Batch`` carries its windows'
``joint_present`` (B, J), which the training losses use to leave those joints out. Nothing of it is stored in
``arrays.npz``: a dataset without the entries (every older one) has every joint present.
"""

from __future__ import annotations

import hashlib
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from kinetween.data.features import FeatureLayout, Normalizer, body_subtree, canonicalize_window, rotate_about_up
from kinetween.data.mirror import fit_mirror, mirror_features, mirror_partners
from kinetween.data.rotations import rot6d_to_rotmat, rotmat_to_rot6d, wrap_angle
from kinetween.data.skeleton import Skeleton, skeleton_from_json
from kinetween.data.splits import SPLIT_FRACTIONS, SPLITS  # noqa: F401  (re-exported)
from kinetween.data.style_jitter import apply_turns, draw_turns
from kinetween.errors import ConfigError, DatasetError
from kinetween.jsonio import read_versioned_json

FORMAT_NAME = "kinetween-dataset"
FORMAT_VERSION = 1


# --------------------------------------------------------------------------------------- windows

def window_frame_indices(arrays, rows, T, offsets=None):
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
    sequence_present: np.ndarray | None = None  # (S, J) bool, ``clip_joint_present`` per sequence; None: all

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
    meta = read_versioned_json(meta_path, DatasetError, version=FORMAT_VERSION, name=FORMAT_NAME, what="dataset",
                               missing=" (not a prepared dataset; run `kinetween prepare`)",
                               again="; prepare the dataset again")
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
    present = clip_joint_present(meta, skeleton, meta_path)
    seq_clip = arrays["sequence_clip"]
    if len(seq_clip) and (seq_clip.min() < 0 or seq_clip.max() >= len(present)):
        raise DatasetError(f"{arrays_path}: sequence_clip points past the {len(present)} clips of {meta_path.name}")
    return Dataset(meta, layout, skeleton, normalizer, arrays, path, present[seq_clip])


def clip_joint_present(meta: dict, skeleton: Skeleton, where="meta.json") -> np.ndarray:
    """(C, J) bool, one row per entry of ``meta["clips"]``: False on the joints its ``absent_joints`` names (body
    joints the clip's rig lacks, holding the reference pose), True elsewhere and on every joint of a clip without
    the entry. DatasetError naming ``where`` and the clip when an entry names a joint the skeleton does not have."""
    index = {n: j for j, n in enumerate(skeleton.names)}
    clips = meta.get("clips", [])
    present = np.ones((len(clips), len(index)), dtype=bool)
    for c, clip in enumerate(clips):
        absent = clip.get("absent_joints") or [] if isinstance(clip, dict) else []
        if not isinstance(absent, list):
            raise DatasetError(f"{where}: clip {c}: absent_joints is not a list of joint names")
        for name in absent:
            if name not in index:
                raise DatasetError(f"{where}: clip {c} ({clip.get('path')!r}): absent joint {str(name)[:60]!r} is "
                                   f"not a joint of the skeleton")
            present[c, index[name]] = False
    return present


def _sequence_present(dataset: Dataset) -> np.ndarray:
    """(S, J) bool joint presence per sequence (every joint for a dataset built without it)."""
    if dataset.sequence_present is not None:
        return dataset.sequence_present
    return np.ones((len(dataset.arrays["sequence_offsets"]) - 1, dataset.skeleton.num_joints), dtype=bool)


# --------------------------------------------------------------------------------------- contents

def clip_content(path: str) -> str:
    """The action a clip shows, from a Bandai-Namco file name (``dataset-1_dance-short_normal_001`` ->
    ``dance-short``); any other name is its own content (its stem's first ``_`` part)."""
    parts = Path(path).stem.split("_")
    return parts[1] if len(parts) >= 3 else parts[0]


def window_contents(dataset: Dataset, split: str) -> list[str]:
    """The content (``clip_content``) of each row of ``dataset.windows(split)``."""
    clips = dataset.meta["clips"]
    seq_clip = dataset.arrays["sequence_clip"]
    return [clip_content(clips[int(seq_clip[s])]["path"]) for s in dataset.windows(split)[:, 0]]


def content_balanced_weights(dataset: Dataset, split: str, power: float) -> np.ndarray | None:
    """Draw probabilities of the rows of ``dataset.windows(split)``: each window weighs (its content's window
    count) ** -power, so 0 is uniform over windows (None: draw as before), 1 gives every content the same share and
    0.5 is between (a content with 100x the windows gets 10x the draws instead of 100x)."""
    if power == 0:
        return None
    contents = window_contents(dataset, split)
    _, inverse, counts = np.unique(contents, return_inverse=True, return_counts=True)
    w = counts[inverse].astype(np.float64) ** -float(power)
    return w / w.sum()


def phase_balanced_weights(dataset: Dataset, split: str) -> np.ndarray:
    """Draw probabilities of the rows of ``dataset.windows(split)`` that weigh each window 1 / (the number of
    frame-phase sequences of its clip): a clip resampled from 120 fps to 15 fps is stored as 8 phase sequences, one
    from 30 fps as 2, so uniform draws would see each second of the first 4 times as often."""
    seq_clip = dataset.arrays["sequence_clip"]
    phases = np.bincount(seq_clip, minlength=len(dataset.meta["clips"]))
    w = 1.0 / phases[seq_clip[dataset.windows(split)[:, 0]]].astype(np.float64)
    return w / w.sum()


# --------------------------------------------------------------------------------------- batches

@dataclass
class Batch:
    """``features`` (B, T, F) world, un-normalised; ``yaw`` (B, T) facing; ``pad_mask`` (B, T) True on padding
    (padded frames repeat the last real frame, so they stay valid rotations); ``lengths`` (B,); ``index`` (B,)
    rows of ``dataset.windows(split)``; ``joint_present`` (B, J) bool, False on the skeleton joints a window's clip
    lacks (``Dataset.sequence_present``), swapped left for right with a mirrored window, the arms' taken with
    another window's arms (``draw_batch``)."""

    features: torch.Tensor
    yaw: torch.Tensor
    pad_mask: torch.Tensor
    lengths: torch.Tensor
    index: torch.Tensor
    joint_present: torch.Tensor | None = None


def arm_columns(dataset: Dataset) -> np.ndarray:
    """Feature columns of the arms: the 6D rotations of the sided joints (``mirror_partners``: a partner other
    than themselves) outside the legs (the subtrees of ``layout.hip_joints``) — on the shipped skeleton the
    shoulder, upper arm, forearm and hand of each side. ConfigError when the skeleton names no such joints."""
    layout, sk = dataset.layout, dataset.skeleton
    try:
        partners = mirror_partners(sk.names)
    except ConfigError as e:
        raise ConfigError(f"train.arm_mix_prob: {dataset.path}: no left/right joint names to find the arms by ({e})")
    legs = set()
    for hip in layout.hip_joints or ():
        legs.update(body_subtree(sk.parents, hip))
    cols = [3 + 6 * i + k for i, j in enumerate(layout.feature_joints)
            if partners[j] != j and j not in legs for k in range(6)]
    if not cols:
        raise ConfigError(f"train.arm_mix_prob: {dataset.path}: the skeleton has no sided joints outside the legs "
                          f"(joints: {', '.join(sk.names)})")
    return np.asarray(cols, dtype=np.int64)


def _batch(dataset: Dataset, split: str, rows: np.ndarray, T: int, offsets=None, extra_yaw=None,
           speed=None, mirror=None, mirrored=None, arm_source=None, arm_cols=None, style=None, turns=None) -> Batch:
    windows = dataset.windows(split)
    if speed is None:
        idx, length = window_frame_indices(dataset.arrays, windows[rows], T, offsets)
        feats, yaw = dataset.arrays["features"][idx], dataset.arrays["yaw"][idx]
    else:
        feats, yaw, length = _warped_frames(dataset.arrays, windows[rows], T, offsets, speed)
    present = _sequence_present(dataset)[windows[rows, 0]]  # (B, J), a fresh array
    if mirrored is not None and mirrored.any():  # feats and yaw are fresh arrays either way: written in place
        feats[mirrored], yaw[mirrored] = mirror_features(feats[mirrored], yaw[mirrored], mirror)
        present[mirrored] = present[mirrored][:, mirror_joint_partners(mirror, dataset.layout, present.shape[1])]
    if arm_source is not None:  # local rotations, so neither the facing nor the yaw below changes them
        take = np.flatnonzero((arm_source >= 0) & (length[np.maximum(arm_source, 0)] >= length))
        feats[np.ix_(take, np.arange(T), arm_cols)] = feats[np.ix_(arm_source[take], np.arange(T), arm_cols)]
        arms = np.unique(np.asarray(dataset.layout.feature_joints)[(np.asarray(arm_cols) - 3) // 6])
        present[np.ix_(take, arms)] = present[np.ix_(arm_source[take], arms)]
    if turns is not None:  # local rotations too: the facing and the yaw below are unchanged
        apply_turns(feats, style, turns)
    angle = dataset.arrays[f"window_yaw_{split}"][rows].astype(np.float32)
    if extra_yaw is not None:
        angle = angle + extra_yaw
    if np.any(angle):
        feats, yaw = rotate_about_up(feats, yaw, angle[:, None])
    return Batch(torch.from_numpy(np.ascontiguousarray(feats, dtype=np.float32)),
                 torch.from_numpy(np.ascontiguousarray(yaw, dtype=np.float32)),
                 torch.from_numpy(np.arange(T)[None, :] >= length[:, None]), torch.from_numpy(length.astype(np.int64)),
                 torch.from_numpy(np.asarray(rows, dtype=np.int64)), torch.from_numpy(present))


def mirror_joint_partners(mirror, layout: FeatureLayout, num_joints: int) -> np.ndarray:
    """(J,) the skeleton joint each joint becomes under ``mirror`` (a ``MirrorMap``: its feature-joint slots' partners),
    itself for joints outside the features: ``present[:, partners]`` is a mirrored window's joint presence."""
    partners = np.arange(num_joints)
    joints = np.asarray(layout.feature_joints)
    partners[joints] = joints[np.asarray(mirror.slots)]
    return partners


def _warped_frames(arrays, rows, T, offsets, speed):
    """Features (B, T, F), yaw (B, T) and lengths (B,) of windows replayed at ``speed`` (B,) times their pace:
    output frame k is sequence frame start + speed * k, interpolated between its two stored neighbours (positions
    linearly, 6D rotations linearly then Gram-Schmidt, yaw along the shorter arc). A faster window reads on past
    its row into the rest of its sequence (same clip, same split) and ends where the sequence does; frames past
    that are edge-padded and counted as padding, as in ``window_frame_indices``."""
    seq = rows[:, 0]
    first = arrays["sequence_offsets"][seq] + rows[:, 1] + offsets
    available = arrays["sequence_offsets"][seq + 1] - first  # frames from the start to the sequence's end
    length = np.minimum(T, np.floor((available - 1) / speed).astype(np.int64) + 1)
    k = np.minimum(np.arange(T)[None, :], length[:, None] - 1)
    u = np.minimum(k * speed[:, None], (available - 1)[:, None])
    lo = np.floor(u).astype(np.int64)
    hi = np.minimum(lo + 1, (available - 1)[:, None])
    frac = (u - lo)[..., None]
    a, b = arrays["features"][first[:, None] + lo], arrays["features"][first[:, None] + hi]
    feats = (a + (b - a) * frac).astype(np.float32)
    B, _, F = feats.shape
    rot = torch.from_numpy(np.ascontiguousarray(feats[..., 3:])).reshape(B, T, -1, 6)
    feats[..., 3:] = rotmat_to_rot6d(rot6d_to_rotmat(rot)).reshape(B, T, F - 3).numpy()
    ya, yb = arrays["yaw"][first[:, None] + lo], arrays["yaw"][first[:, None] + hi]
    turn = wrap_angle(yb - ya)
    yaw = wrap_angle(ya + turn * frac[..., 0]).astype(np.float32)
    return feats, yaw, length


def draw_batch(dataset: Dataset, split: str, batch_size: int, rng: np.random.Generator, window: int | None = None,
               random_yaw: bool = True, subset: np.ndarray | None = None, time_warp: float = 1.0,
               time_warp_prob: float = 0.5, mirror=None, mirror_prob: float = 0.0,
               weights: np.ndarray | None = None, arm_mix_prob: float = 0.0,
               arm_cols: np.ndarray | None = None, style=None) -> Batch:
    """``batch_size`` windows drawn uniformly with replacement, ``window`` frames long (default the dataset's;
    longer stored windows are cropped at a random offset, shorter ones padded).

    ``random_yaw`` turns each window about the vertical axis by a uniform random angle (on top of any stored
    ``paper_rotations`` yaw). Canonicalising at a frame of the window removes any such rotation exactly, so the
    augmentation only matters to a loop that uses world features or perturbs the reference facing.
    ``subset`` restricts the draw to those rows of ``dataset.windows(split)`` (a DDP rank's shard).
    ``time_warp`` > 1 replays a ``time_warp_prob`` share of the windows at a speed drawn log-uniformly from
    [1 / time_warp, time_warp] (``_warped_frames``): the same motions faster and slower, so that training sees
    more tempi than the captured ones. 1 (the default) draws nothing extra, so the random stream is unchanged.
    ``mirror`` (a ``data.mirror.MirrorMap``) with ``mirror_prob`` > 0 mirrors that share of the windows left to
    right (``data.mirror.mirror_features``); 0 (the default) draws nothing extra either.
    ``weights`` (one per row of ``dataset.windows(split)``, e.g. ``content_balanced_weights``) draws rows with
    those probabilities (renormalised over ``subset``) instead of uniformly.
    ``arm_mix_prob`` > 0 (with ``arm_cols``, from ``arm_columns``) gives that share of the windows the arms of
    another window of the batch, frame for frame: the arms' local rotations are copied, the hips, spine, head,
    legs and root path stay. Only a partner at least as long (no padding under the window's own frames) is
    taken; a window left without one keeps its own arms. 0 (the default) draws nothing extra.
    ``style`` (a ``data.style_jitter.StyleJitter``) turns each window's trunk, collars and upper arms by a constant
    random rotation; None (the default) draws nothing extra.
    """
    windows = dataset.windows(split)
    if len(windows) == 0:
        raise DatasetError(f"{dataset.path}: split {split!r} has no windows")
    T = window or dataset.window
    if weights is not None:
        pool = np.arange(len(windows)) if subset is None else np.asarray(subset)
        p = weights[pool] / weights[pool].sum()
        rows = rng.choice(pool, size=batch_size, p=p)
    else:
        rows = rng.integers(0, len(windows), size=batch_size) if subset is None else rng.choice(subset,
                                                                                                 size=batch_size)
    spare = np.maximum(windows[rows, 2] - T, 0)
    offsets = (rng.random(batch_size) * (spare + 1)).astype(np.int64)
    extra = rng.uniform(-np.pi, np.pi, size=batch_size).astype(np.float32) if random_yaw else None
    speed = None
    if time_warp > 1.0:
        warped = rng.random(batch_size) < time_warp_prob
        log_speed = rng.uniform(-np.log(time_warp), np.log(time_warp), size=batch_size)
        speed = np.where(warped, np.exp(log_speed), 1.0)
    mirrored = rng.random(batch_size) < mirror_prob if mirror is not None and mirror_prob > 0 else None
    arm_source = None
    if arm_mix_prob > 0:
        if arm_cols is None:
            raise ValueError("draw_batch: arm_mix_prob > 0 needs arm_cols (data.dataset.arm_columns)")
        mixed = rng.random(batch_size) < arm_mix_prob
        partner = (np.arange(batch_size) + rng.integers(1, max(batch_size, 2), size=batch_size)) % batch_size
        arm_source = np.where(mixed & (batch_size > 1), partner, -1)
    turns = draw_turns(style, batch_size, rng) if style is not None else None
    return _batch(dataset, split, rows, T, offsets, extra, speed, mirror, mirrored, arm_source, arm_cols, style, turns)


def iterate_windows(dataset: Dataset, split: str, batch_size: int = 64, window: int | None = None):
    """Every window of ``split`` once, in stored order, as Batches (no random rotation; cropped at the start)."""
    n, T = len(dataset.windows(split)), window or dataset.window
    for a in range(0, n, batch_size):
        yield _batch(dataset, split, np.arange(a, min(a + batch_size, n)), T)


def dataset_mirror(dataset: Dataset, windows: int = 256):
    """The left-right ``MirrorMap`` of a dataset's skeleton, fitted on ``windows`` training windows spread evenly
    over the split (canonical at their first frame; deterministic, so a resumed run gets the same one)."""
    n = len(dataset.windows("train"))
    batch = _batch(dataset, "train", np.unique(np.linspace(0, n - 1, min(n, windows)).round().astype(np.int64)),
                   dataset.window)
    canonical = canonicalize_window(batch.features.double(), batch.yaw.double(), 0)
    return fit_mirror(canonical, dataset.layout, dataset.skeleton.names, dataset.skeleton.parents,
                      dataset.skeleton.end_sites)
