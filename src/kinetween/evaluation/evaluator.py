"""The fixed feature extractor for FID / Diversity / Multimodality: a motion autoencoder (Adewole et al. 2024 use
a motion autoencoder's 256-d embedding, following Guo et al. 2020).

A window of T frames of normalised canonical features (canonical at frame 0, normalised with the evaluator's own
stored statistics) goes through a 1D-convolutional encoder to a 256-d embedding, and a mirrored decoder
reconstructs the features from it. Only the encoder is used for evaluation; the decoder gives the training signal
and the reconstruction error reported beside the embedding. The evaluator is saved as a folder:

    config.json            format, architecture, data conventions (skeleton, layout, stats, fps, window),
                           training summary and validation reconstruction error
    evaluator.safetensors  weights
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from kinetween.data.dataset import canonicalize_window, draw_batch, iterate_windows, load_dataset, skeleton_from_json
from kinetween.data.features import FeatureLayout, Normalizer, features_to_positions
from kinetween.errors import CheckpointError, ConfigError
from kinetween.training.checkpoint import _write_dir, dataset_json

FORMAT_NAME = "kinetween-evaluator"
FORMAT_VERSION = 1
GROUND = [0, 2]  # the trajectory joint's ground-plane position features (x, z; y is up)
__all__ = ["EvaluatorConfig", "Evaluator", "train_evaluator", "load_evaluator", "save_evaluator"]


@dataclass(frozen=True)
class EvaluatorConfig:
    feature_dim: int
    window: int
    channels: int = 64  # conv width; with 32 latent channels the whole model stays under 2 MB at F = 129
    latent_channels: int = 32
    embed_dim: int = 256  # the paper's (and Guo et al.'s) embedding size
    kernel: int = 3
    # The ground-plane root position grows over a window; the network sees (and emits) its per-frame change times
    # this factor and integrates it back, which halved the position error in a short trial. 0 = absolute.
    root_velocity_scale: float = 5.0

    @property
    def padded_window(self) -> int:
        return int(math.ceil(self.window / 4) * 4)  # two stride-2 stages


class MotionAutoencoder(nn.Module):
    """x (B, T, F) normalised -> embedding (B, E); decode (B, E) -> (B, T, F)."""

    def __init__(self, cfg: EvaluatorConfig):
        super().__init__()
        self.cfg = cfg
        F, C, L, k = cfg.feature_dim, cfg.channels, cfg.latent_channels, cfg.kernel
        self.steps = cfg.padded_window // 4
        act, groups = nn.GELU(), 8  # group norm: trained markedly faster than plain convolutions in a trial
        self.encoder = nn.Sequential(
            nn.Conv1d(F, C, k, padding=k // 2), nn.GroupNorm(groups, C), act,
            nn.Conv1d(C, C, 4, stride=2, padding=1), nn.GroupNorm(groups, C), act,
            nn.Conv1d(C, L, 4, stride=2, padding=1), act)
        self.to_embedding = nn.Linear(L * self.steps, cfg.embed_dim)
        self.from_embedding = nn.Linear(cfg.embed_dim, L * self.steps)
        self.decoder = nn.Sequential(
            act, nn.ConvTranspose1d(L, C, 4, stride=2, padding=1), nn.GroupNorm(groups, C), act,
            nn.ConvTranspose1d(C, C, 4, stride=2, padding=1), nn.GroupNorm(groups, C), act,
            nn.Conv1d(C, F, k, padding=k // 2))

    def _prepare(self, x: torch.Tensor, pad_mask: torch.Tensor | None) -> torch.Tensor:
        """Edge-pad: padded frames (and the frames added up to a multiple of 4) repeat the last real frame."""
        B, T, F = x.shape
        if T != self.cfg.window or F != self.cfg.feature_dim:
            raise ConfigError(f"evaluator: expects windows of {self.cfg.window} frames x {self.cfg.feature_dim} "
                              f"features, got {T} x {F}")
        if pad_mask is not None and pad_mask.any():
            last = (~pad_mask).long().cumsum(1).argmax(1)  # (B,) index of the last real frame
            idx = torch.minimum(torch.arange(T, device=x.device)[None, :], last[:, None])
            x = torch.gather(x, 1, idx[..., None].expand(B, T, F))
        extra = self.cfg.padded_window - T
        if extra:
            x = torch.cat([x, x[:, -1:].expand(B, extra, F)], dim=1)
        k = self.cfg.root_velocity_scale
        if k:
            ground = x[:, :, GROUND]
            x = x.clone()
            x[:, :, GROUND] = torch.cat([ground[:, :1], ground[:, 1:] - ground[:, :-1]], dim=1) * k
        return x

    def embed(self, features_norm: torch.Tensor, pad_mask: torch.Tensor | None = None) -> torch.Tensor:
        """(B, T, F) normalised features, pad_mask (B, T) True on padding -> (B, E) embeddings."""
        h = self.encoder(self._prepare(features_norm, pad_mask).transpose(1, 2))  # (B, L, T/4)
        return self.to_embedding(h.flatten(1))

    def decode(self, embedding: torch.Tensor) -> torch.Tensor:
        h = self.from_embedding(embedding).reshape(len(embedding), self.cfg.latent_channels, self.steps)
        out = self.decoder(h).transpose(1, 2)[:, :self.cfg.window]  # (B, T, F)
        k = self.cfg.root_velocity_scale
        if k:
            ground = torch.cumsum(out[:, :, GROUND] / k, dim=1)  # back from per-frame change to position
            out = torch.cat([ground[..., :1], out[..., 1:2], ground[..., 1:], out[..., 3:]], dim=-1)
        return out

    def forward(self, features_norm, pad_mask=None):
        return self.decode(self.embed(features_norm, pad_mask))


class Evaluator:
    """A loaded evaluator: ``net`` (eval mode), its data conventions, ``info`` (training summary)."""

    def __init__(self, net: MotionAutoencoder, normalizer: Normalizer, layout: FeatureLayout, skeleton,
                 fps: float, data: dict, info: dict):
        self.net, self.normalizer, self.layout, self.skeleton, self.fps = net, normalizer, layout, skeleton, fps
        self.data, self.info = data, info
        self.window = net.cfg.window

    @torch.no_grad()
    def embed(self, features_norm: torch.Tensor, pad_mask: torch.Tensor | None = None,
              batch_size: int = 256) -> np.ndarray:
        """(B, T, F) normalised canonical features (canonical at frame 0) -> (B, E) float64 embeddings."""
        out = [self.net.embed(features_norm[a:a + batch_size].float(),
                              None if pad_mask is None else pad_mask[a:a + batch_size])
               for a in range(0, len(features_norm), batch_size)]
        return torch.cat(out).double().numpy()

    def embed_features(self, features: torch.Tensor, pad_mask: torch.Tensor | None = None) -> np.ndarray:
        """(B, T, F) un-normalised canonical features -> (B, E): normalises with the evaluator's own stats."""
        return self.embed(self.normalizer.normalize(features.float()), pad_mask)


def _val_errors(net: MotionAutoencoder, dataset, normalizer: Normalizer, split: str = "val") -> dict:
    """Reconstruction RMSE on ``split``: normalised units over features; cm (data units) over FK joint positions,
    globally and relative to the trajectory joint (the pose without the root's path)."""
    sq, n, sq_cm, n_cm, sq_body = 0.0, 0, 0.0, 0, 0.0
    net.eval()
    with torch.no_grad():
        for b in iterate_windows(dataset, split, batch_size=64):
            x = canonicalize_window(b.features.double(), b.yaw.double(), 0).float()
            valid = ~b.pad_mask
            rec = normalizer.denormalize(net(normalizer.normalize(x), b.pad_mask))
            err = (normalizer.normalize(rec) - normalizer.normalize(x))[valid]
            sq, n = sq + float((err ** 2).sum()), n + err.numel()
            p_true = features_to_positions(x.double(), dataset.layout, dataset.skeleton.parents)[valid]
            p_rec = features_to_positions(rec.double(), dataset.layout, dataset.skeleton.parents)[valid]
            d = p_rec - p_true  # (frames, Jb, 3)
            sq_cm, n_cm = sq_cm + float((d ** 2).sum()), n_cm + d.shape[0] * d.shape[1]
            sq_body += float(((d - d[:, :1]) ** 2).sum())  # relative to the trajectory joint
    if n == 0:
        return {"split": split, "windows": 0, "rmse_normalised": None, "rmse_cm": None, "rmse_body_cm": None}
    return {"split": split, "windows": int(len(dataset.windows(split))), "rmse_normalised": math.sqrt(sq / n),
            "rmse_cm": math.sqrt(sq_cm / n_cm), "rmse_body_cm": math.sqrt(sq_body / n_cm)}


def save_evaluator(path, net: MotionAutoencoder, data: dict, info: dict) -> None:
    """Write the evaluator folder atomically (a temp folder swapped into place)."""
    meta = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "config": asdict(net.cfg), "data": data,
            "info": info}
    weights = {k: v.detach().contiguous().cpu() for k, v in net.state_dict().items()}
    _write_dir(Path(path), {"evaluator.safetensors": lambda p: save_file(weights, str(p)),
                            "config.json": lambda p: p.write_text(json.dumps(meta, indent=1))})


def train_evaluator(data_dir, out_dir, *, steps: int = 2000, batch_size: int = 64, lr: float = 2e-3, seed: int = 0,
                    config: EvaluatorConfig | None = None, progress: bool = False) -> dict:
    """Train the autoencoder on the training split of a prepared dataset (windows canonical at frame 0) and save
    it to ``out_dir``. Returns the summary written into its config.json (validation reconstruction error)."""
    if steps < 1 or batch_size < 1:
        raise ConfigError(f"train_evaluator: steps and batch_size must be >= 1, got {steps}, {batch_size}")
    t0 = time.perf_counter()
    ds = load_dataset(data_dir)
    cfg = config or EvaluatorConfig(ds.layout.feature_dim, ds.window)
    if cfg.feature_dim != ds.layout.feature_dim or cfg.window != ds.window:
        raise ConfigError(f"train_evaluator: config is for {cfg.feature_dim} features x {cfg.window} frames, the "
                          f"dataset has {ds.layout.feature_dim} x {ds.window}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = MotionAutoencoder(cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / 100) * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * s / steps))))
    norm = ds.normalizer
    from tqdm import tqdm

    losses = []
    net.train()
    for _ in tqdm(range(steps), desc="evaluator", unit="step", disable=not progress):
        b = draw_batch(ds, "train", batch_size, rng, random_yaw=False)
        x = norm.normalize(canonicalize_window(b.features.double(), b.yaw.double(), 0).float())
        valid = (~b.pad_mask).float()[..., None]
        loss = (((net(x, b.pad_mask) - x) ** 2) * valid).sum() / (valid.sum() * x.shape[-1])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        sched.step()
        losses.append(loss.item())
    val = _val_errors(net, ds, norm, "val" if len(ds.windows("val")) else "train")
    info = {"steps": steps, "batch_size": batch_size, "lr": lr, "seed": seed, "seconds": time.perf_counter() - t0,
            "final_train_mse": float(np.mean(losses[-50:])), "parameters": sum(p.numel() for p in net.parameters()),
            "validation": val, "dataset": str(data_dir)}
    save_evaluator(out_dir, net, dataset_json(ds), info)
    return info


def load_evaluator(path) -> Evaluator:
    """Read an evaluator folder. Raises CheckpointError naming the file when it is missing or unusable."""
    path = Path(path)
    cfg_file = path / "config.json"
    try:
        meta = json.loads(cfg_file.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{cfg_file}: missing (not an evaluator; train one with `kinetween train-evaluator`)") \
            from None
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise CheckpointError(f"{cfg_file}: cannot read ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise CheckpointError(f"{cfg_file}: not a kinetween evaluator")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{cfg_file}: format version {meta.get('format_version')}, expected {FORMAT_VERSION}")
    try:
        cfg = EvaluatorConfig(**meta["config"])
        data = meta["data"]
        normalizer = Normalizer.from_json(data["normalizer"])
        layout = FeatureLayout.from_json(data["layout"])
        skeleton = skeleton_from_json(data["skeleton"])
        fps = float(data["fps"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{cfg_file}: incomplete or invalid ({err})") from None
    net = MotionAutoencoder(cfg)
    try:
        net.load_state_dict(load_file(str(path / "evaluator.safetensors")))
    except (SafetensorError, OSError, FileNotFoundError, RuntimeError) as err:
        raise CheckpointError(f"{path / 'evaluator.safetensors'}: cannot load weights "
                              f"({str(err).splitlines()[0]})") from None
    net.eval()
    return Evaluator(net, normalizer, layout, skeleton, fps, data, meta.get("info", {}))
