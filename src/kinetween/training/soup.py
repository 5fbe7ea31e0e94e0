"""Weight averaging of fine-tuned checkpoints (a uniform "model soup", Wortsman et al. 2022).

Runs fine-tuned from the same checkpoint with different augmentations or random streams end in nearby minima;
the mean of their EMA weights often scores better than either (on this project's data, two stage-4 runs from the
stage-3 checkpoint: README "Training recipe"). Only checkpoints that are the same model over the same features
can be averaged: the same model config, skeleton, feature layout, normaliser, frame rate, window, data hash and
residual scale. Anything else is a CheckpointError naming the checkpoint and what differs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from kinetween.config import config_from_json
from kinetween.errors import CheckpointError, ConfigError
from kinetween.training.checkpoint import load_ema, load_model, read_config, save_checkpoint

SAME_DATA = ("skeleton", "layout", "normalizer", "fps", "window", "data_hash")


def average_checkpoints(paths, out, score=None) -> dict:
    """Write the mean of the EMA weights of ``paths`` (two or more checkpoint folders) to ``out`` as a sampling
    checkpoint (config and data of the first; ``info["soup"]`` lists the ingredients). ``score``, a function of
    the loaded soup (a KinetweenModel) to a float, e.g. its validation benchmark score, is measured on the written
    checkpoint and saved as ``info["best_val"]`` (None without it). Returns its info."""
    paths = [Path(p) for p in paths]
    out = Path(out)
    if len(paths) < 2:
        raise CheckpointError(f"average: needs two or more checkpoints, got {len(paths)}")
    if any(out.resolve() == p.resolve() for p in paths):
        raise CheckpointError(f"average: {out} is one of the checkpoints to average; write the soup elsewhere")
    metas = [read_config(p) for p in paths]
    try:
        configs = [config_from_json(m["config"]) for m in metas]
    except ConfigError as err:
        raise CheckpointError(f"average: a checkpoint's config.json is invalid ({err})") from None
    first, first_data = paths[0], metas[0]["data"]
    for path, meta, cfg in zip(paths[1:], metas[1:], configs[1:]):
        if cfg.model != configs[0].model:
            diff = [k for k, v in vars(cfg.model).items() if getattr(configs[0].model, k) != v]
            raise CheckpointError(f"average: {path} is another model than {first} (model.{', model.'.join(diff)})")
        for key in SAME_DATA:
            if meta["data"].get(key) != first_data.get(key):
                raise CheckpointError(f"average: {path} has another data.{key} than {first}")
        a, b = first_data.get("residual_scale"), meta["data"].get("residual_scale")
        if (a is None) != (b is None) or (a is not None and not np.allclose(a, b, rtol=1e-6, atol=0)):
            raise CheckpointError(f"average: {path} scales the residual differently from {first} "
                                  "(data.residual_scale: fine-tune both with the same train.seed)")
    states = [load_ema(p, c) for p, c in zip(paths, configs)]
    soup = {k: torch.stack([s[k].float() for s in states]).mean(0) if states[0][k].is_floating_point()
            else states[0][k] for k in states[0]}
    infos = [m["info"] for m in metas]
    info = {"step": max(i.get("step", 0) for i in infos), "world_size": infos[0].get("world_size", 1),
            "train_seconds": sum(i.get("train_seconds", 0.0) for i in infos),
            "best_val": None,
            "parameters": infos[0].get("parameters"),
            "soup": [{"path": str(p), "step": i.get("step"), "best_val": i.get("best_val")}
                     for p, i in zip(paths, infos)]}
    save_checkpoint(out, config=configs[0], data=first_data, ema_state=soup, info=info)
    if score is not None:  # scored as it will be loaded, then the same weights saved again with the score
        info["best_val"] = float(score(load_model(out)))
        save_checkpoint(out, config=configs[0], data=first_data, ema_state=soup, info=info)
    return info
