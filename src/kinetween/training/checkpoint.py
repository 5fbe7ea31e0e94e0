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
before any weight is loaded. The checksums are ``checksums.py``, the schema ``checkpoint_schema.py``.
"""

from __future__ import annotations

import functools
import json
import math
import os
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load as load_bytes
from safetensors.torch import save as save_bytes

from kinetween.config import Config, config_from_json, config_to_json
from kinetween.data.features import FeatureLayout, Normalizer
from kinetween.data.skeleton import skeleton_from_json, skeleton_to_json
from kinetween.diffusion.conditioning import KinetweenModel
from kinetween.diffusion.schedule import make_schedule
from kinetween.errors import CheckpointError, ConfigError, quote, write_reason
from kinetween.fileio import open_regular
from kinetween.folderio import write_dir_atomic
from kinetween.jsonio import check_format, read_json_file
from kinetween.model.denoiser import Denoiser, ModelConfig
from kinetween.training.checkpoint_schema import _is_int, _is_num, check_config_json
from kinetween.training.checksums import SUMS, _verify, read_sums, sums_text

FORMAT_VERSION = 1
CHECKPOINT_FILES = ("config.json", "model.safetensors", "train_state.safetensors", "state.json")
MAX_WEIGHTS_BYTES = 8 << 30
MAX_PARAMETERS = 2_000_000_000


def dataset_json(dataset, residual_scale=None) -> dict:
    """What a model needs from its dataset; ``residual_scale`` (F,) see diffusion/conditioning.py."""
    return {"skeleton": skeleton_to_json(dataset.skeleton), "layout": dataset.layout.to_json(),
            "normalizer": dataset.normalizer.to_json(), "fps": dataset.meta["fps"],
            "window": dataset.meta["window"], "data_hash": dataset.meta.get("data_hash"),
            "residual_scale": None if residual_scale is None else np.asarray(residual_scale, dtype=float).tolist()}


def _bytes_writer(data: bytes):
    return lambda p: p.write_bytes(data)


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
    from kinetween.folderio import RunLock, recover_dir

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
