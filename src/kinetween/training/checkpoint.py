"""Checkpoints: a folder with safetensors weights and JSON, written atomically, describing itself.

    config.json               format version, the resolved Config, and what the model needs from its dataset
                              (skeleton, feature layout, feature stats, fps, window, data hash)
    model.safetensors         the EMA weights, the ones used for sampling
    train_state.safetensors   raw weights, optimiser moments and torch RNG state (resume only)
    state.json                step, best validation loss, optimiser settings, numpy RNG state (resume only)

No pickle anywhere.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from kinetween.config import Config, config_from_json, config_to_json
from kinetween.data.features import FeatureLayout, Normalizer
from kinetween.data.skeleton import skeleton_from_json, skeleton_to_json
from kinetween.diffusion.conditioning import KinetweenModel
from kinetween.diffusion.schedule import make_schedule
from kinetween.errors import CheckpointError, ConfigError
from kinetween.fileio import write_dir_atomic
from kinetween.model.denoiser import Denoiser

FORMAT_VERSION = 1


def dataset_json(dataset, residual_scale=None) -> dict:
    """What a model needs from its dataset; ``residual_scale`` (F,) see diffusion/conditioning.py."""
    return {"skeleton": skeleton_to_json(dataset.skeleton), "layout": dataset.layout.to_json(),
            "normalizer": dataset.normalizer.to_json(), "fps": dataset.meta["fps"],
            "window": dataset.meta["window"], "data_hash": dataset.meta.get("data_hash"),
            "residual_scale": None if residual_scale is None else np.asarray(residual_scale, dtype=float).tolist()}


def _json_writer(obj):
    return lambda p: p.write_text(json.dumps(obj, indent=1))


def save_checkpoint(path, *, config: Config, data: dict, ema_state: dict, info: dict,
                    model_state: dict | None = None, optimizer=None, np_rng=None, half: bool = False):
    """Save a checkpoint folder. With ``optimizer`` etc. it can be resumed; without, it is for sampling only."""
    weights = {k: (v.half() if half and v.is_floating_point() else v).contiguous().cpu()
               for k, v in ema_state.items()}
    files = {"config.json": _json_writer({"format_version": FORMAT_VERSION, "config": config_to_json(config),
                                          "data": data, "info": info}),
             "model.safetensors": lambda p: save_file(weights, str(p))}
    if optimizer is not None:
        tensors = {f"model.{k}": v.contiguous().cpu() for k, v in model_state.items()}
        opt = optimizer.state_dict()
        for idx, st in opt["state"].items():
            for name, value in st.items():
                tensors[f"opt.{idx}.{name}"] = torch.as_tensor(value).contiguous().cpu()
        tensors["rng.torch"] = torch.get_rng_state()
        files["train_state.safetensors"] = lambda p: save_file(tensors, str(p))
        files["state.json"] = _json_writer({"param_groups": opt["param_groups"], "info": info,
                                            "np_rng": np_rng.bit_generator.state if np_rng is not None else None})
    write_dir_atomic(Path(path), files)


def read_config(path) -> dict:
    path = Path(path)
    cfg_file = path / "config.json"
    if not cfg_file.is_file():
        raise CheckpointError(f"{path}: not a kinetween checkpoint (no config.json)")
    try:
        meta = json.loads(cfg_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{cfg_file}: corrupt JSON ({err})") from None
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{cfg_file}: format version {meta.get('format_version')}, expected {FORMAT_VERSION}")
    return meta


def load_model(path, device: str = "cpu") -> KinetweenModel:
    """Load a checkpoint folder for sampling. Raises CheckpointError naming the file when it is unusable."""
    path = Path(path)
    meta = read_config(path)
    try:
        config = config_from_json(meta["config"])
        data = meta["data"]
        skeleton = skeleton_from_json(data["skeleton"])
        layout = FeatureLayout.from_json(data["layout"])
        normalizer = Normalizer.from_json(data["normalizer"])
        scale = data.get("residual_scale")
        residual_scale = None if scale is None else np.asarray(scale, dtype=np.float32)
        if residual_scale is not None and residual_scale.shape != normalizer.mean.shape:
            raise ValueError(f"residual_scale has {residual_scale.shape} entries, features {normalizer.mean.shape}")
    except (KeyError, TypeError, ValueError, ConfigError) as err:
        raise CheckpointError(f"{path / 'config.json'}: incomplete or invalid ({err})") from None
    denoiser = Denoiser(config.model)
    state = load_ema(path)
    try:
        denoiser.load_state_dict({k: v.float() for k, v in state.items()})
    except RuntimeError as err:
        raise CheckpointError(f"{path / 'model.safetensors'}: weights do not match the config "
                              f"({str(err).splitlines()[0]})") from None
    denoiser.eval()
    model = KinetweenModel(denoiser, make_schedule(config.diffusion), config, skeleton, layout, normalizer,
                           float(data["fps"]), int(data["window"]), meta.get("info", {}), residual_scale)
    return model.to(device)


def load_ema(path) -> dict:
    """The EMA weights (``model.safetensors``) of a checkpoint folder, as stored (fp16 in a shipped model)."""
    path = Path(path)
    try:
        return load_file(str(path / "model.safetensors"))
    except (SafetensorError, OSError, FileNotFoundError) as err:
        raise CheckpointError(f"{path / 'model.safetensors'}: cannot read weights ({err})") from None


def load_train_state(path, model, optimizer):
    """Restore raw weights, optimiser and RNG from a resumable checkpoint; returns (info, np_rng_state)."""
    path = Path(path)
    try:
        tensors = load_file(str(path / "train_state.safetensors"))
        state = json.loads((path / "state.json").read_text())
    except (SafetensorError, OSError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{path}: cannot resume ({err})") from None
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    opt_state: dict = {}
    for k, v in tensors.items():
        if k.startswith("opt."):
            _, idx, name = k.split(".", 2)
            opt_state.setdefault(int(idx), {})[name] = v
    optimizer.load_state_dict({"state": opt_state, "param_groups": state["param_groups"]})
    torch.set_rng_state(tensors["rng.torch"])
    return state["info"], state.get("np_rng")


def np_rng_from_state(state) -> np.random.Generator:
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    return rng
