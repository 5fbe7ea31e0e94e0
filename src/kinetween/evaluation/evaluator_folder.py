"""The saved evaluator: ``save_evaluator`` writes its folder (config.json and evaluator.safetensors) atomically,
``load_evaluator`` reads it back as an ``Evaluator``, which embeds and classifies windows of canonical features."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from kinetween.data.features import FeatureLayout, Normalizer
from kinetween.data.skeleton import skeleton_from_json
from kinetween.errors import CheckpointError
from kinetween.evaluation.evaluator_corruptions import CLASSES
from kinetween.evaluation.evaluator_net import EvaluatorConfig, MotionEvaluatorNet, motion_input
from kinetween.folderio import write_dir_atomic
from kinetween.jsonio import read_versioned_json

FORMAT_NAME = "kinetween-evaluator"
FORMAT_VERSION = 2  # 1: autoencoder of normalised features (could not tell interpolation from real motion)


class Evaluator:
    """A loaded evaluator: ``net`` (eval mode), its data conventions, ``info`` (training summary)."""

    def __init__(self, net: MotionEvaluatorNet, normalizer: Normalizer, layout: FeatureLayout, skeleton,
                 fps: float, data: dict, info: dict):
        self.net, self.normalizer, self.layout, self.skeleton, self.fps = net, normalizer, layout, skeleton, fps
        self.data, self.info = data, info
        self.window = net.cfg.window

    @torch.no_grad()
    def embed(self, features_norm: torch.Tensor, pad_mask: torch.Tensor | None = None,
              batch_size: int = 256) -> np.ndarray:
        """(B, T, F) canonical features (canonical at frame 0) normalised with the evaluator's feature stats ->
        (B, E) float64 embeddings."""
        out = []
        for a in range(0, len(features_norm), batch_size):
            pm = None if pad_mask is None else pad_mask[a:a + batch_size]
            x = self.normalizer.denormalize(features_norm[a:a + batch_size].double())
            out.append(self.net.embed(motion_input(x, self.layout, self.skeleton.parents, self.fps, pm)))
        if not out:
            return np.zeros((0, self.net.cfg.embed_dim))
        return torch.cat(out).double().numpy()

    def embed_features(self, features: torch.Tensor, pad_mask: torch.Tensor | None = None) -> np.ndarray:
        """(B, T, F) un-normalised canonical features (canonical at frame 0) -> (B, E) float64 embeddings."""
        return self.embed(self.normalizer.normalize(features.float()), pad_mask)

    @torch.no_grad()
    def classify(self, features: torch.Tensor, pad_mask: torch.Tensor | None = None) -> np.ndarray:
        """(B, T, F) un-normalised canonical features -> (B, K) class probabilities over CLASSES."""
        x = motion_input(features, self.layout, self.skeleton.parents, self.fps, pad_mask)
        return torch.softmax(self.net.classifier(self.net.embed(x)), -1).double().numpy()


def save_evaluator(path, net: MotionEvaluatorNet, data: dict, info: dict) -> None:
    """Write the evaluator folder atomically (a temp folder swapped into place)."""
    meta = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "config": asdict(net.cfg), "classes": CLASSES,
            "data": data, "info": info}
    weights = {k: v.detach().contiguous().cpu() for k, v in net.state_dict().items()}
    write_dir_atomic(Path(path), {"evaluator.safetensors": lambda p: save_file(weights, str(p)),
                                  "config.json": lambda p: p.write_text(json.dumps(meta, indent=1))})


def load_evaluator(path) -> Evaluator:
    """Read an evaluator folder. Raises CheckpointError naming the file when it is missing or unusable."""
    path = Path(path)
    cfg_file = path / "config.json"
    meta = read_versioned_json(cfg_file, CheckpointError, version=FORMAT_VERSION, name=FORMAT_NAME, what="evaluator",
                               missing=" (not an evaluator; train one with `kinetween train-evaluator`)",
                               again=" (retrain it with `kinetween train-evaluator`)")
    try:
        cfg = EvaluatorConfig(**meta["config"])
        data = meta["data"]
        normalizer = Normalizer.from_json(data["normalizer"])
        layout = FeatureLayout.from_json(data["layout"])
        skeleton = skeleton_from_json(data["skeleton"])
        fps = float(data["fps"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{cfg_file}: incomplete or invalid ({err})") from None
    net = MotionEvaluatorNet(cfg)
    try:
        net.load_state_dict(load_file(str(path / "evaluator.safetensors")))
    except (SafetensorError, OSError, FileNotFoundError, RuntimeError) as err:
        raise CheckpointError(f"{path / 'evaluator.safetensors'}: cannot load weights "
                              f"({str(err).splitlines()[0]})") from None
    net.eval()
    return Evaluator(net, normalizer, layout, skeleton, fps, data, meta.get("info", {}))
