"""Checkpoints: a folder with safetensors weights and JSON, written atomically, describing itself.

    config.json               format version, the resolved Config, and what the model needs from its dataset
                              (skeleton, feature layout, feature stats, fps, window, data hash)
    model.safetensors         the EMA weights, the ones used for sampling
    train_state.safetensors   raw weights, optimiser moments and torch RNG state (resume only)
    state.json                step, best validation loss, optimiser settings, numpy RNG state (resume only)
    SHA256SUMS                the SHA-256 of every other file (``sha256sum -c`` format)

No pickle anywhere. Every file is verified against SHA256SUMS where it is read (a flipped byte anywhere is a
CheckpointError, not different motion), and config.json is also checked against its schema (types, ranges,
shapes that agree), so that a checkpoint from before SHA256SUMS, which still loads, cannot crash or exhaust
memory either. The weights' shapes are compared with the config's model (built on the meta device, no memory)
before any weight is loaded.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load as load_bytes
from safetensors.torch import save as save_bytes

from kinetween.config import Config, LossWeights, TrainConfig, config_from_json, config_to_json
from kinetween.data.features import FeatureLayout, Normalizer
from kinetween.data.skeleton import skeleton_from_json, skeleton_to_json
from kinetween.diffusion.conditioning import KinetweenModel
from kinetween.diffusion.schedule import DiffusionConfig, make_schedule
from kinetween.errors import CheckpointError, ConfigError, quote, write_reason
from kinetween.fileio import (MAX_FPS, MAX_JOINTS, MAX_OUTPUT_FRAMES, MIN_FPS, open_regular, read_bytes_limited,
                              write_dir_atomic)
from kinetween.jsonio import check_format, read_json_file
from kinetween.model.denoiser import Denoiser, ModelConfig

FORMAT_VERSION = 1
SUMS = "SHA256SUMS"
CHECKPOINT_FILES = ("config.json", "model.safetensors", "train_state.safetensors", "state.json")
MAX_WEIGHTS_BYTES = 8 << 30
MAX_DIFFUSION_STEPS = 100_000
MAX_PARAMETERS = 2_000_000_000


def dataset_json(dataset, residual_scale=None) -> dict:
    """What a model needs from its dataset; ``residual_scale`` (F,) see diffusion/conditioning.py."""
    return {"skeleton": skeleton_to_json(dataset.skeleton), "layout": dataset.layout.to_json(),
            "normalizer": dataset.normalizer.to_json(), "fps": dataset.meta["fps"],
            "window": dataset.meta["window"], "data_hash": dataset.meta.get("data_hash"),
            "residual_scale": None if residual_scale is None else np.asarray(residual_scale, dtype=float).tolist()}


def _bytes_writer(data: bytes):
    return lambda p: p.write_bytes(data)


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open_regular(path) as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sums_text(folder, names) -> str:
    """SHA256SUMS contents for ``names`` in ``folder`` (``sha256sum`` format: "HEX  NAME")."""
    return "".join(f"{_sha256_file(Path(folder) / n)}  {n}\n" for n in names)


def write_sums(folder, names=None) -> None:
    """(Re)write ``folder/SHA256SUMS`` over ``names`` (default: every other file in the folder)."""
    folder = Path(folder)
    if names is None:
        names = sorted(p.name for p in folder.iterdir() if p.is_file() and p.name != SUMS and not p.name.startswith("."))
    (folder / SUMS).write_text(sums_text(folder, names))


def save_checkpoint(path, *, config: Config, data: dict, ema_state: dict, info: dict,
                    model_state: dict | None = None, optimizer=None, np_rng=None, half: bool = False):
    """Save a checkpoint folder. With ``optimizer`` etc. it can be resumed; without, it is for sampling only.
    Every file is written into a temp folder with its checksum in SHA256SUMS, and the folder swapped in."""
    weights = {k: (v.half() if half and v.is_floating_point() else v).contiguous().cpu()
               for k, v in ema_state.items()}
    meta = {"format_version": FORMAT_VERSION, "config": config_to_json(config), "data": data, "info": info}
    files = {"config.json": _bytes_writer(json.dumps(meta, indent=1).encode()),
             "model.safetensors": _bytes_writer(save_bytes(weights))}
    if optimizer is not None:
        tensors = {f"model.{k}": v.contiguous().cpu() for k, v in model_state.items()}
        opt = optimizer.state_dict()
        for idx, st in opt["state"].items():
            for name, value in st.items():
                tensors[f"opt.{idx}.{name}"] = torch.as_tensor(value).contiguous().cpu()
        tensors["rng.torch"] = torch.get_rng_state()
        files["train_state.safetensors"] = _bytes_writer(save_bytes(tensors))
        files["state.json"] = _bytes_writer(json.dumps(
            {"param_groups": opt["param_groups"], "info": info,
             "np_rng": np_rng.bit_generator.state if np_rng is not None else None}, indent=1).encode())
    names = list(files)
    files[SUMS] = lambda p: p.write_text(sums_text(p.parent, names))
    try:
        write_dir_atomic(Path(path), files)
    except OSError as err:  # a full disk: the old checkpoint is still in place
        raise CheckpointError(f"{path}: cannot write file: {write_reason(err)}") from None


# --- reading, verified -------------------------------------------------------------------------------------

def read_sums(path) -> dict[str, str] | None:
    """{file name: sha256 hex} from ``path/SHA256SUMS``, None when the checkpoint has none (saved before them)."""
    path = Path(path)
    f = path / SUMS
    if not f.is_file():
        return None
    try:
        text = read_bytes_limited(f, 1 << 20, "checksum list").decode("utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{f}: cannot read the checksums ({getattr(err, 'strerror', None) or err})") from None
    sums = {}
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        digest, sep, name = line.partition("  ")
        name = name.lstrip("*")
        if not sep or len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest.lower()) or not name:
            raise CheckpointError(f"{f}:{i}: not a checksum line ({quote(line)})")
        sums[name] = digest.lower()
    return sums


def _verify(path: Path, name: str, sums: dict | None) -> None:
    """``path/name`` must match its checksum when the checkpoint has SHA256SUMS."""
    if sums is None:
        return
    f = path / name
    if name not in sums:
        raise CheckpointError(f"{f}: not listed in {SUMS}; the checkpoint is incomplete or was changed")
    try:
        actual = _sha256_file(f)
    except OSError as err:
        raise CheckpointError(f"{f}: cannot read file: {err.strerror or err}") from None
    if actual != sums[name]:
        raise CheckpointError(f"{f}: checksum mismatch with {SUMS} (the file is corrupt or was changed after it was "
                              f"saved)")


def _missing_hint(path: Path) -> str:
    old = path.parent / f".{path.name}.old"
    return f" (a save was interrupted: {old} holds it; `kinetween train --resume` restores it)" if old.is_dir() else ""


def _read_json(path: Path, name: str, sums: dict | None) -> object:
    _verify(path, name, sums)
    return read_json_file(path / name, CheckpointError, "checkpoint JSON file")


def read_config(path, *, require_checksums: bool = False) -> dict:
    """``config.json`` of a checkpoint folder, verified against SHA256SUMS and checked against its schema."""
    path = Path(path)
    cfg_file = path / "config.json"
    if not cfg_file.is_file():
        raise CheckpointError(f"{path}: not a kinetween checkpoint (no config.json){_missing_hint(path)}")
    sums = read_sums(path)
    if sums is None and require_checksums:
        raise CheckpointError(f"{path}: no {SUMS}; the shipped model cannot be verified (reinstall kinetween)")
    meta = check_format(_read_json(path, "config.json", sums), cfg_file, CheckpointError, version=FORMAT_VERSION)
    try:
        check_config_json(meta)
    except (ValueError, TypeError, KeyError, ConfigError) as err:
        raise CheckpointError(f"{cfg_file}: invalid ({str(err)[:300]})") from None
    _check_model_size(path, meta)
    return meta


def _check_model_size(path: Path, meta: dict) -> None:
    """The model config.json describes must be one that model.safetensors can hold (counted on the meta device,
    before anything is allocated): a config edited to d_model=1e6 is an error, not a 4 TB allocation."""
    try:
        config = config_from_json(meta["config"])
        n = sum(v.numel() for v in _expected_state(config).values())
    except Exception as err:  # a config the model cannot even be built from
        raise CheckpointError(f"{path / 'config.json'}: invalid model config ({str(err).splitlines()[0][:200]})") from None
    weights = path / "model.safetensors"
    size = weights.stat().st_size if weights.is_file() else None
    if n > MAX_PARAMETERS or (size is not None and 2 * n > size):
        raise CheckpointError(f"{path / 'config.json'}: describes a model of {n:,} parameters"
                              + (f", more than {weights.name} ({size:,} bytes) holds" if size is not None else "")
                              + "; the checkpoint is corrupt")


# --- the schema of config.json -----------------------------------------------------------------------------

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


def _read_tensors(path: Path, name: str, sums: dict | None) -> dict:
    f = path / name
    _verify(path, name, sums)
    try:
        with open_regular(f) as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > MAX_WEIGHTS_BYTES:
                raise CheckpointError(f"{f}: {size / 1e9:.1f} GB is larger than a kinetween checkpoint can be")
            data = fh.read()
        return load_bytes(data)
    except FileNotFoundError:
        raise CheckpointError(f"{f}: missing") from None
    except CheckpointError:
        raise
    except OSError as err:
        raise CheckpointError(f"{f}: cannot read file: {err.strerror or err}") from None
    except Exception as err:  # SafetensorError and whatever else a corrupt header makes the reader raise
        raise CheckpointError(f"{f}: corrupt weights ({str(err).splitlines()[0][:200] if str(err) else type(err).__name__})") \
            from None


def _check_shapes(state: dict, expected: dict, f: Path) -> None:
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        what = f"missing {quote(missing[0])}" if missing else f"unexpected {quote(extra[0])}"
        raise CheckpointError(f"{f}: weights do not match the config ({what}; {len(missing)} missing, "
                              f"{len(extra)} unexpected)")
    for k, v in expected.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise CheckpointError(f"{f}: weights do not match the config ({quote(k)} is {tuple(state[k].shape)}, "
                                  f"expected {tuple(v.shape)})")
        if not state[k].is_floating_point() and v.is_floating_point():
            raise CheckpointError(f"{f}: weights do not match the config ({quote(k)} is {state[k].dtype})")


def _expected_state(config: Config) -> dict:
    """The Denoiser's state-dict shapes for ``config``, built on the meta device (no memory); one build per model
    config (reading a checkpoint checks its size, then its weights)."""
    try:
        return dict(_meta_state(config.model))
    except TypeError:  # a config with an unhashable field: build it each time
        return dict(_meta_state.__wrapped__(config.model))


@functools.lru_cache(maxsize=8)
def _meta_state(model_config: ModelConfig) -> dict:
    with torch.device("meta"):
        return Denoiser(model_config).state_dict()


def load_model(path, device: str = "cpu", *, require_checksums: bool = False) -> KinetweenModel:
    """Load a checkpoint folder for sampling. Raises CheckpointError naming the file when it is unusable: missing,
    not matching SHA256SUMS (``require_checksums``: SHA256SUMS must exist, as for the shipped model), invalid
    config.json, weights that do not fit the config."""
    path = Path(path)
    meta = read_config(path, require_checksums=require_checksums)
    try:
        config = config_from_json(meta["config"])
        data = meta["data"]
        skeleton = skeleton_from_json(data["skeleton"])
        layout = FeatureLayout.from_json(data["layout"])
        normalizer = Normalizer.from_json(data["normalizer"])
        scale = data.get("residual_scale")
        residual_scale = None if scale is None else np.asarray(scale, dtype=np.float32)
    except (KeyError, TypeError, ValueError, ConfigError) as err:
        raise CheckpointError(f"{path / 'config.json'}: incomplete or invalid ({str(err)[:300]})") from None
    state = load_ema(path, config)
    try:
        with torch.device("meta"):  # no random initialisation of weights about to be replaced (half a second)
            denoiser = Denoiser(config.model)
        denoiser.load_state_dict({k: v.float() for k, v in state.items()}, assign=True)
    except (RuntimeError, ValueError, ConfigError) as err:
        raise CheckpointError(f"{path / 'model.safetensors'}: weights do not match the config "
                              f"({str(err).splitlines()[0][:200]})") from None
    denoiser.eval()
    model = KinetweenModel(denoiser, make_schedule(config.diffusion), config, skeleton, layout, normalizer,
                           float(data["fps"]), int(data["window"]), meta.get("info", {}), residual_scale)
    return model.to(device)


def load_ema(path, config: Config | None = None) -> dict:
    """The EMA weights (``model.safetensors``) of a checkpoint folder, as stored (fp16 in a shipped model),
    verified against SHA256SUMS; with ``config`` (default: the folder's own), their names and shapes are checked
    against the model it describes."""
    path = Path(path)
    if config is None:
        try:
            config = config_from_json(read_config(path)["config"])
        except ConfigError as err:
            raise CheckpointError(f"{path / 'config.json'}: invalid ({err})") from None
    state = _read_tensors(path, "model.safetensors", read_sums(path))
    _check_shapes(state, _expected_state(config), path / "model.safetensors")
    return state


def load_train_state(path, model, optimizer):
    """Restore raw weights, optimiser and RNG from a resumable checkpoint; returns (info, np_rng_state). Every
    file is verified and checked (also the EMA weights the caller loads next), so that a corrupt checkpoint is a
    CheckpointError before anything is changed."""
    path = Path(path)
    sums = read_sums(path)
    meta = read_config(path)
    tensors = _read_tensors(path, "train_state.safetensors", sums)
    state = _read_json(path, "state.json", sums)
    expected = model.state_dict()
    f = path / "train_state.safetensors"
    _check_shapes({k[6:]: v for k, v in tensors.items() if k.startswith("model.")}, expected, f)
    try:
        _check_shapes(load_ema(path, config_from_json(meta["config"])), expected, path / "model.safetensors")
    except ConfigError as err:
        raise CheckpointError(f"{path / 'config.json'}: invalid ({err})") from None
    sj = path / "state.json"
    if not isinstance(state, dict) or not isinstance(state.get("param_groups"), list) or \
            not isinstance(state.get("info"), dict):
        raise CheckpointError(f"{sj}: expected an object with param_groups and info")
    info = state["info"]
    if not (_is_int(info.get("step")) and info["step"] >= 0):
        raise CheckpointError(f"{sj}: info.step must be a non-negative integer, got {quote(info.get('step'))}")
    bv = info.get("best_val")
    if not (isinstance(bv, (int, float)) and not isinstance(bv, bool) and not math.isnan(bv)):
        raise CheckpointError(f"{sj}: info.best_val must be a number, got {quote(bv)}")
    if not _is_num(info.get("train_seconds", 0.0)):
        raise CheckpointError(f"{sj}: info.train_seconds must be a number")
    if "rng.torch" not in tensors or tensors["rng.torch"].dtype != torch.uint8:
        raise CheckpointError(f"{f}: the torch RNG state is missing or corrupt")
    np_state = state.get("np_rng")
    if np_state is not None:
        try:
            np_rng_from_state(np_state)
        except Exception as err:  # whatever numpy makes of a corrupt state
            raise CheckpointError(f"{sj}: np_rng is not a numpy generator state ({str(err)[:100]})") from None
    opt_state: dict = {}
    try:
        for k, v in tensors.items():
            if k.startswith("opt."):
                _, idx, name = k.split(".", 2)
                opt_state.setdefault(int(idx), {})[name] = v
        saved_model = {n: p.detach().clone() for n, p in model.state_dict().items()}
        saved_opt = optimizer.state_dict()
        try:
            model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
            optimizer.load_state_dict({"state": opt_state, "param_groups": state["param_groups"]})
            torch.set_rng_state(tensors["rng.torch"])
        except BaseException:
            model.load_state_dict(saved_model)
            optimizer.load_state_dict(saved_opt)
            raise
    except Exception as err:  # whatever torch makes of a corrupt optimiser or RNG state
        raise CheckpointError(f"{path}: cannot resume (optimiser or RNG state does not fit: "
                              f"{str(err).splitlines()[0][:200] if str(err) else type(err).__name__})") from None
    return info, np_state


def recover_run(out_dir) -> list[str]:
    """Under the run folder's lock: complete a checkpoint swap that a kill cut short (``last/`` restored from
    ``.last.old``), remove stale temp folders. Nothing is deleted that holds the only copy of a checkpoint."""
    from kinetween.fileio import RunLock, recover_dir

    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return []
    with RunLock(out_dir):
        return recover_dir(out_dir / "last", locked=True) + recover_dir(out_dir / "best", locked=True)


def np_rng_from_state(state) -> np.random.Generator:
    if not isinstance(state, dict) or state.get("bit_generator") != "PCG64":
        raise ValueError("expected a PCG64 state")
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    return rng
