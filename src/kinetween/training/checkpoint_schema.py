"""The schema of a checkpoint's ``config.json``: ``check_config_json`` checks types, ranges and shapes that agree
(the Config's sections against their dataclasses, the skeleton, feature layout, normaliser, residual scale, fps and
window), so that a checkpoint without SHA256SUMS, or an edited one, cannot crash or exhaust memory.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from kinetween.config import LossWeights, TrainConfig, config_from_json
from kinetween.data.skeleton import skeleton_from_json
from kinetween.diffusion.schedule import DiffusionConfig
from kinetween.errors import quote
from kinetween.fileio import MAX_FPS, MAX_JOINTS, MAX_OUTPUT_FRAMES, MIN_FPS
from kinetween.model.denoiser import ModelConfig

MAX_DIFFUSION_STEPS = 100_000


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return (_is_int(v) or isinstance(v, float)) and math.isfinite(v) and abs(v) < 1e300


def _check_fields(d, cls, where: str) -> None:
    """Every key of ``d`` a field of dataclass ``cls`` with a value of the default's type."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected an object")
    defaults = {f.name: (f.default if f.default is not dataclasses.MISSING else f.default_factory())
                for f in dataclasses.fields(cls)}
    for key, value in d.items():
        if key not in defaults:
            raise ValueError(f"{where}.{str(key)[:40]}: unknown key")
        want = defaults[key]
        if key == "bf16":  # true, false or "auto" (train.bf16)
            ok = isinstance(value, bool) or value == "auto"
        elif isinstance(want, bool):
            ok = isinstance(value, bool)
        elif isinstance(want, int):
            ok = _is_int(value) and abs(value) <= 10**9
        elif isinstance(want, float):
            ok = _is_num(value)
        elif isinstance(want, str):
            ok = isinstance(value, str) and len(value) < 1000
        elif isinstance(want, dict):
            ok = isinstance(value, dict) and all(isinstance(k, str) and _is_num(v) for k, v in value.items())
        elif dataclasses.is_dataclass(want):
            _check_fields(value, type(want), f"{where}.{key}")
            ok = True
        else:
            ok = True
        if not ok:
            raise ValueError(f"{where}.{key}: expected {type(want).__name__}, got {quote(json.dumps(value))}")


def _num_array(v, shape, where: str, positive: bool = False) -> np.ndarray:
    if not isinstance(v, list):
        raise ValueError(f"{where}: expected a list")
    try:
        a = np.asarray(v, dtype=np.float64)
    except (ValueError, TypeError):
        raise ValueError(f"{where}: expected numbers") from None
    if a.shape != tuple(shape):
        raise ValueError(f"{where}: expected shape {tuple(shape)}, got {a.shape}")
    if not np.isfinite(a).all() or (positive and not (a > 0).all()):
        raise ValueError(f"{where}: values must be finite{' and positive' if positive else ''}")
    return a


def check_config_json(meta: dict) -> None:
    """Raise ValueError naming the first key of ``meta`` (config.json) that is missing, mistyped, out of range
    or inconsistent with the others."""
    cfg = meta.get("config")
    if not isinstance(cfg, dict):
        raise ValueError("config: expected an object")
    for section, cls in (("model", ModelConfig), ("diffusion", DiffusionConfig), ("train", TrainConfig)):
        if section not in cfg:
            raise ValueError(f"config.{section}: missing")
        _check_fields(cfg[section], cls, f"config.{section}")
    if isinstance(cfg["train"].get("losses"), dict):
        _check_fields(cfg["train"]["losses"], LossWeights, "config.train.losses")
    if not 1 <= cfg["diffusion"].get("num_steps", 1) <= MAX_DIFFUSION_STEPS:
        raise ValueError(f"config.diffusion.num_steps: must be from 1 to {MAX_DIFFUSION_STEPS}")
    for key in ("d_model", "ff_dim", "num_heads", "context_layers", "denoiser_layers", "feature_dim", "window"):
        v = cfg["model"].get(key, 1)
        if not 0 <= v <= 1_000_000:
            raise ValueError(f"config.model.{key}: {v} is out of range")
    config = config_from_json(cfg)  # the dataclasses' own checks (ConfigError)

    data = meta.get("data")
    if not isinstance(data, dict):
        raise ValueError("data: expected an object")
    for key in ("skeleton", "layout", "normalizer", "fps", "window"):
        if key not in data:
            raise ValueError(f"data.{key}: missing")
    sk = data["skeleton"]
    if not isinstance(sk, dict):
        raise ValueError("data.skeleton: expected an object")
    # The JSON's types and sizes here; the structure (distinct names, parents before children, known channels,
    # End Sites on joints) is the Skeleton's own check, the one every reader of a skeleton goes through.
    names, parents, channels = sk.get("names"), sk.get("parents"), sk.get("channels")
    if not isinstance(names, list) or not 1 <= len(names) <= MAX_JOINTS or not all(
            isinstance(n, str) and 0 < len(n) < 1000 for n in names):
        raise ValueError(f"data.skeleton.names: expected 1 to {MAX_JOINTS} joint names")
    J = len(names)
    if not isinstance(parents, list) or not all(_is_int(p) for p in parents):
        raise ValueError("data.skeleton.parents: expected a parent index per joint (-1 for the root)")
    _num_array(sk.get("offsets"), (J, 3), "data.skeleton.offsets")
    if not isinstance(channels, list) or not all(isinstance(c, list) and all(isinstance(x, str) for x in c)
                                                 for c in channels):
        raise ValueError("data.skeleton.channels: expected a list of BVH channel names per joint")
    ends = sk.get("end_sites", {})
    if not isinstance(ends, dict):
        raise ValueError("data.skeleton.end_sites: expected an object")
    for k, v in ends.items():
        if not (isinstance(k, str) and k.isdigit()):
            raise ValueError(f"data.skeleton.end_sites: {quote(k)} is not a joint index")
        _num_array(v, (3,), f"data.skeleton.end_sites.{k}")
    try:
        skeleton_from_json(sk)
    except ValueError as err:
        raise ValueError(f"data.{err}") from None
    lay = data["layout"]
    if not isinstance(lay, dict):
        raise ValueError("data.layout: expected an object")
    traj, fj, hips = lay.get("trajectory_joint"), lay.get("feature_joints"), lay.get("hip_joints")
    if not (_is_int(traj) and 0 <= traj < J):
        raise ValueError("data.layout.trajectory_joint: expected a joint index")
    if not (isinstance(fj, list) and fj and all(_is_int(j) and 0 <= j < J for j in fj) and len(set(fj)) == len(fj)
            and fj[0] == traj):
        raise ValueError("data.layout.feature_joints: expected distinct joint indices, the trajectory joint first")
    if hips is not None and not (isinstance(hips, list) and len(hips) == 2 and all(_is_int(j) and 0 <= j < J
                                                                                  for j in hips)):
        raise ValueError("data.layout.hip_joints: expected two joint indices or null")
    _num_array(lay.get("static_rotations"), (J, 4), "data.layout.static_rotations")
    _num_array(lay.get("local_positions"), (J, 3), "data.layout.local_positions")
    F = 3 + 6 * len(fj)
    norm = data["normalizer"]
    if not isinstance(norm, dict):
        raise ValueError("data.normalizer: expected an object")
    _num_array(norm.get("mean"), (F,), "data.normalizer.mean")
    _num_array(norm.get("std"), (F,), "data.normalizer.std", positive=True)
    if data.get("residual_scale") is not None:
        _num_array(data["residual_scale"], (F,), "data.residual_scale", positive=True)
    fps, window = data["fps"], data["window"]
    if not (_is_num(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise ValueError(f"data.fps: expected a frame rate from {MIN_FPS:g} to {MAX_FPS:g}, got {quote(fps)}")
    if not (_is_int(window) and 2 <= window <= MAX_OUTPUT_FRAMES):
        raise ValueError(f"data.window: expected an integer from 2 to {MAX_OUTPUT_FRAMES}, got {quote(window)}")
    if config.model.feature_dim != F:
        raise ValueError(f"config.model.feature_dim: {config.model.feature_dim} does not match the layout's {F} "
                         "features")
    if data.get("data_hash") is not None and not isinstance(data["data_hash"], str):
        raise ValueError("data.data_hash: expected a string")
    if not isinstance(meta.get("info", {}), dict):
        raise ValueError("info: expected an object")
