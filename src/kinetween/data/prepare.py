"""``prepare``: folders of BVH (or AMASS) clips -> a prepared dataset folder (``arrays.npz`` + ``meta.json``),
the layout that ``kinetween.data.dataset`` documents and loads.

Clips are read in parallel processes, resampled, checked against the majority's skeleton, split 80/10/10 by
clip, cut into windows, and the training split's feature statistics are stored with them; the folder is written
atomically, so an interrupted run leaves the old dataset (or nothing) in place.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from kinetween.data.dataset import FORMAT_NAME, FORMAT_VERSION, window_frame_indices, data_hash
from kinetween.data.features import (WORLD, Normalizer, canonicalize_window, facing_yaw, make_layout,
                                     motion_to_features)
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.rig_mapping import is_body_skeleton
from kinetween.data.skeleton import Skeleton, skeleton_to_json
from kinetween.data.sources import find_clips, open_clip
from kinetween.data.splits import RULE as SPLIT_RULE, SPLIT_FRACTIONS, SPLITS, clip_key, split_clips
from kinetween.errors import BVHError, ConfigError, DatasetError, write_reason
from kinetween.fileio import MAX_FPS, MAX_JOINT_FRAMES, MAX_OUTPUT_FRAMES, MIN_FPS
from kinetween.folderio import recover_dir, write_dir_atomic

__all__ = ["prepare", "PrepareSummary"]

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
    retargeted: list[str] = field(default_factory=list)  # "path: rig, absent: body joints"

    def __str__(self) -> str:
        lines = [f"prepared {self.out_dir} from {self.files} BVH files in {self.seconds:.1f} s: {self.fps:g} fps, "
                 f"windows of {self.window} frames (training stride {self.stride})",
                 f"  {'split':<6}{'clips':>7}{'sequences':>11}{'minutes':>9}{'windows':>9}"]
        for s in SPLITS:
            lines.append(f"  {s:<6}{self.clips[s]:>7}{self.sequences[s]:>11}{self.minutes[s]:>9.2f}{self.windows[s]:>9}")
        for what, items in ((f"dropped (shorter than {self.min_frames} frames)", self.dropped),
                            ("retargeted (another rig onto the body)", self.retargeted),
                            ("refused (skeleton differs from the majority)", self.refused),
                            ("unreadable", self.unreadable)):
            lines.append(f"  {what}: {len(items)}")
            lines += [f"    {item}" for item in items[:10]] + ([f"    ... and {len(items) - 10} more"] if len(items) > 10 else [])
        lines.append(f"  arrays.npz {self.arrays_mb:.1f} MB, sha256 {self.data_hash[:16]}")
        return "\n".join(lines)


def _read_clip(path: str):
    # Runs in a worker: return the error text, since BVHError does not survive pickling.
    from kinetween.errors import AMASSError

    try:
        return open_clip(path), None
    except (BVHError, AMASSError) as err:
        return None, str(err)


def _die_with_parent(parent: int) -> None:
    """Worker initializer: the worker ends when ``prepare``'s process does, however that ends (kill -9 included):
    Linux's parent-death signal, and a watchdog thread for systems without it."""
    import signal
    import threading

    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)

    def watch():
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


class _Serial:
    """In-process stand-in for the pool (workers=1): no process start-up, easier to debug."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, fn, items, chunksize=1):
        return map(fn, items)


def _comparable(motion, animated) -> Skeleton:
    """The skeleton with the translations actually used as offsets (position channels replace offsets in the
    shared data), and animated translations (the trajectory) zeroed, for ``Skeleton.same_layout``."""
    sk = motion.skeleton
    offsets = motion.local_positions[0].copy()
    offsets[animated] = 0.0
    return Skeleton(sk.names, sk.parents, offsets, sk.channels, sk.end_sites)


def _body_of(motion):
    """The body other rigs are retargeted onto: the majority's skeleton when it is the training skeleton, with
    the bone lengths of its first clip's first frame (None otherwise: other rigs are refused)."""
    from kinetween.data.retarget import BODY_JOINTS, make_body

    if tuple(motion.skeleton.names) != BODY_JOINTS:
        return None
    return make_body(motion.skeleton, motion.local_positions[0])


def _retarget(motion, body):
    """A clip of another rig -> ((the clip on ``body``, its meta entry), None), or (None, why it does not map).
    Body joints the rig lacks keep the body's reference (standing) pose relative to their parent; the hands' twist
    moves into the forearms (``limb_calibration.forearm_twist``)."""
    from kinetween.data.limb_calibration import forearm_twist
    from kinetween.data.retarget import detect_mapping, rig_to_body
    from kinetween.errors import RetargetError

    try:
        mapping = detect_mapping(motion.skeleton)
        on_body, mask = rig_to_body(motion, mapping, body=body)
        on_body = forearm_twist(on_body)  # each forearm turning as the training body's do
    except RetargetError as err:
        return None, str(err)
    if not (np.isfinite(on_body.local_rotations).all() and np.isfinite(on_body.local_positions).all()):
        return None, "retargeting gave values that are not finite"
    names = body.skeleton.names
    absent = [names[b] for b in range(1, len(names)) if not mask[b]]
    rig = f"{motion.skeleton.num_joints} joints, root {motion.skeleton.names[0]!r}"
    return (on_body, {"retargeted_from": rig, "absent_joints": absent}), None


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


_DATASET_FILES = ("arrays.npz", "meta.json")


def _check_out_dir(out: Path):
    """``out`` may be new, empty, a kinetween dataset, or what an interrupted ``prepare`` left (its files only,
    e.g. ``arrays.npz`` without ``meta.json``, or their temp files): all are replaced. Anything else is refused."""
    recover_dir(out)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        try:
            ours = json.loads((out / "meta.json").read_text()).get("format") == FORMAT_NAME
        except (OSError, ValueError, AttributeError):
            ours = False
        if not ours:
            names = [p.name for p in out.iterdir()]
            ours = all(n in _DATASET_FILES or any(n.startswith(f".{f}.") for f in _DATASET_FILES) for n in names)
        if not ours:
            raise DatasetError(f"{out}: folder is not empty and is not a kinetween dataset; refusing to overwrite it")


def prepare(sources, out_dir, *, fps: float = 15.0, window: int = 75, stride: int | None = None, seed: int = 0,
            workers: int | None = None, min_frames: int | None = None, progress: bool = True,
            paper_rotations: int = 0) -> PrepareSummary:
    """Read every clip under ``sources`` (folders, searched recursively, ``.zip`` archives, read in place, or
    files; BVH and AMASS ``.npz``), resample to ``fps``, split 80/10/10 by clip name (``data.splits``: adding clips
    never moves the ones already there), cut windows and write ``out_dir/arrays.npz`` and ``meta.json``.

    Unreadable files are skipped with a warning; a clip of another rig (other joint names or hierarchy) is retargeted
    onto the majority's skeleton when the majority is the training skeleton and the clip's joints map onto that body
    (``data.retarget``: its ``meta.json`` entry says ``retargeted_from`` and the ``absent_joints``, which keep the
    body's standing pose relative to their parent), else refused (a refused file named explicitly in ``sources``
    raises DatasetError; so is a clip of the majority's rig with other bone lengths); clips shorter than ``min_frames``
    (default window // 5, one second at the paper's 15 fps and 75 frames) at ``fps`` are dropped; shorter than ``window`` they are one short window. Training
    windows start every ``stride`` frames (default window // 8), validation and test windows do not overlap.
    Normalisation statistics come from the training windows canonicalised at their first frame (the training
    loop canonicalises at the first key frame, which is near the start). ``paper_rotations=k`` stores each
    training window k times with fixed random yaws (drawn with ``seed``), as the paper augments; off by default since
    ``canonicalize_window`` removes any global yaw.
    """
    t0 = time.perf_counter()
    if not (MIN_FPS <= fps <= MAX_FPS) or not 2 <= window <= MAX_OUTPUT_FRAMES:
        raise ConfigError(f"prepare: need fps from {MIN_FPS:g} to {MAX_FPS:g} and window from 2 to "
                          f"{MAX_OUTPUT_FRAMES}, got fps={fps}, window={window}")
    stride = max(1, window // 8) if stride is None else stride
    min_frames = max(2, window // 5) if min_frames is None else min_frames
    if stride < 1 or min_frames < 1 or paper_rotations < 0:
        raise ConfigError(f"prepare: stride, min_frames must be >= 1 and paper_rotations >= 0, got "
                          f"stride={stride}, min_frames={min_frames}, paper_rotations={paper_rotations}")
    out = Path(out_dir)
    _check_out_dir(out)
    roots, found = find_clips(sources)
    if not found:
        raise DatasetError(f"no .bvh or AMASS .npz files under {', '.join(roots)}")

    # Parse in parallel; results come back in file order, so everything after is deterministic.
    paths = [f.path for f in found]
    workers = min(workers or os.cpu_count() or 1, len(paths))
    with ProcessPoolExecutor(workers, initializer=_die_with_parent, initargs=(os.getpid(),)) if workers > 1 \
            else _Serial() as pool:
        results = list(tqdm(pool.map(_read_clip, paths, chunksize=2), total=len(paths), desc="reading BVH",
                            unit="file", disable=not progress))
    # A clip whose resampled length would exceed what kinetween holds (a "Frame Time: 1000" clip at 15 fps) is
    # unreadable too, before any resampling allocates it.
    for i, (m, _) in enumerate(results):
        if m is not None:
            n = (m.num_frames - 1) * max(1.0, fps / m.fps) + 1
            if n * m.skeleton.num_joints > MAX_JOINT_FRAMES:
                results[i] = (None, f"{paths[i]}: {m.num_frames} frames at {m.fps:g} fps resampled to {fps:g} fps would "
                                    f"be {int(n):,} frames, more than kinetween holds")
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
    # The clips kept as they are: the largest group on the training skeleton (other rigs are retargeted onto it,
    # even when they are more), else the largest group.
    on_body = [g for g in groups if _body_of(clips[g[0]][1]) is not None]
    major = max(on_body or groups, key=len)
    refused, retargeted, moved = [], {}, []
    body = _body_of(clips[major[0]][1])
    for i in sorted(set(range(len(clips))) - set(major)):
        why = "; ".join(d for d in comparable[major[0]].same_layout(comparable[i]) if d) or "different layout"
        msg = f"{clips[i][0].path}: skeleton differs from the majority of {len(major)} clips ({why})"
        other_rig = not is_body_skeleton(clips[i][1].skeleton, clips[major[0]][1].skeleton)
        if body is not None and other_rig:  # another rig (other joints): onto the body when they map there
            done, reason = _retarget(clips[i][1], body)
            if done is not None:
                retargeted[i] = done
                continue
            msg += f", and it does not map onto the body: {reason}"
        if clips[i][0].explicit:
            raise DatasetError(msg)
        refused.append(msg)
    if refused:
        warnings.warn(f"refused {len(refused)} clip(s):\n  " + "\n  ".join(refused), stacklevel=2)
    for i, (motion, info) in sorted(retargeted.items()):
        moved.append(f"{clips[i][0].path}: {info['retargeted_from']}, absent: "
                     f"{', '.join(info['absent_joints']) or 'none'}")
        clips[i] = (clips[i][0], motion)
    keep = sorted(set(major) | set(retargeted))
    rig_info = {clips[i][0].path: retargeted[i][1] for i in retargeted}
    clips = [clips[i] for i in keep]

    # Resample: every frame phase of an integer ratio is its own sequence.
    resampled, dropped = [], []
    for src, m in clips:
        ratio = m.fps / fps
        k = int(round(ratio)) if abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1 else 1
        phases = [m.resample(fps, phase) for phase in range(k)]
        if phases[0].num_frames < min_frames:
            dropped.append(f"{src.path} ({phases[0].num_frames} frames at {fps:g} fps)")
        else:
            resampled.append(({"root": src.root, "path": src.rel, "source_fps": m.fps, "source_frames": m.num_frames,
                               **rig_info.get(src.path, {})},
                              [p for p in phases if p.num_frames >= min_frames]))
    if not resampled:
        raise DatasetError(f"every clip is shorter than min_frames={min_frames} at {fps:g} fps")
    split_of = split_clips([clip_key(info["path"]) for info, _ in resampled])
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
            feats.append(motion_to_features(seq, layout, WORLD))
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
              "retargeted": len(moved),
              "clips": clip_count, "sequences": seq_count, "windows": {s: len(arrays[f"windows_{s}"]) for s in SPLITS},
              "minutes": {s: round(v, 4) for s, v in minutes.items()}, "frames": int(offsets[-1])}
    meta = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "fps": fps, "window": window, "stride": stride,
            "min_frames": min_frames, "split_rule": SPLIT_RULE, "split_fractions": list(SPLIT_FRACTIONS),
            "paper_rotations": paper_rotations, "stats_reference": "first frame of each training window",
            "roots": roots, "clips": [info for info, _ in resampled], "dropped": dropped, "refused": refused,
            "retargeted": moved, "unreadable": unreadable, "skeleton": skeleton_to_json(clips[0][1].skeleton), "layout": layout.to_json(),
            "stats": normalizer.to_json(), "counts": counts, "data_hash": digest}
    # One folder swap: a kill leaves the old dataset or the new one, never arrays without their meta.json.
    try:
        write_dir_atomic(out, {"arrays.npz": lambda p: np.savez(p, **arrays),
                               "meta.json": lambda p: p.write_text(json.dumps(meta, indent=1))})
    except OSError as err:
        raise DatasetError(f"{out}: cannot write file: {write_reason(err)}") from None
    return PrepareSummary(out, len(found), fps, window, stride, clip_count, seq_count, minutes, counts["windows"],
                          dropped, refused, unreadable, min_frames, time.perf_counter() - t0,
                          (out / "arrays.npz").stat().st_size / 1e6, digest, moved)


def _fit_normalizer(arrays, window: int, chunk: int = 256) -> Normalizer:
    """Mean/std over the valid frames of the training windows, each canonicalised at its first frame."""
    rows = arrays["windows_train"]
    F = arrays["features"].shape[1]
    total, total_sq, count = np.zeros(F), np.zeros(F), 0
    for a in range(0, len(rows), chunk):
        idx, length = window_frame_indices(arrays, rows[a:a + chunk], window)
        x = canonicalize_window(arrays["features"][idx].astype(np.float64), arrays["yaw"][idx].astype(np.float64), 0)
        x = x[np.arange(window)[None, :] < length[:, None]]  # (frames, F) without padding
        total, total_sq, count = total + x.sum(0), total_sq + (x * x).sum(0), count + len(x)
    mean = total / count
    std = np.sqrt(np.maximum(total_sq / count - mean * mean, 0.0))
    return Normalizer.from_moments(mean, std)
