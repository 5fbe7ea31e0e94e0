"""The fixed feature extractor for FID / Diversity / Multimodality: a 256-d motion embedding (Adewole et al. 2024
use a motion autoencoder's embedding, following Guo et al. 2020), trained so that it sees dynamics.

Input. A window of T frames of canonical features (canonical at frame 0) is turned into what motion looks like,
per frame: the joint positions of the trajectory joint's subtree relative to the trajectory joint's ground point
(J x 3), every joint's velocity (J x 3, cm/s, canonical frame), the trajectory joint's ground position (x, z) and
a 1/0 channel marking real frames (padding repeats the last real frame and is zeroed). The first three are
normalised with statistics of the training windows stored in the weights.

Network. A 1D-convolutional encoder (two convolutions, two stride-2 stages, flatten, linear) gives the embedding;
two heads train it: a mirrored decoder reconstructs the input from the embedding (keeps the content: pose, path,
speed), and a linear classifier on the embedding tells real windows from corruptions of them (interpolation and
zero-velocity from random key frames, smooth time warps, per-frame jitter, temporal smoothing), so that the
dynamics that make motion look real move the embedding. Only the encoder is used for evaluation.

The evaluator is saved as a folder:

    config.json            format, architecture, data conventions (skeleton, layout, stats, fps, window),
                           training summary and validation errors (reconstruction, classification)
    evaluator.safetensors  weights (with the input statistics)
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
import torch.nn.functional as F_
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from kinetween.data.dataset import draw_batch, iterate_windows, load_dataset
from kinetween.data.features import (FeatureLayout, Normalizer, body_subtree, canonicalize_window,
                                     features_to_positions, reference_frame, to_frame)
from kinetween.data.interpolation import interpolation, zero_velocity
from kinetween.data.skeleton import skeleton_from_json
from kinetween.errors import CheckpointError, ConfigError
from kinetween.folderio import write_dir_atomic
from kinetween.jsonio import read_versioned_json
from kinetween.training.checkpoint import dataset_json

FORMAT_NAME = "kinetween-evaluator"
FORMAT_VERSION = 2  # 1: autoencoder of normalised features (could not tell interpolation from real motion)
CORRUPTIONS = ("interpolation", "zero_velocity", "time_warp", "jitter", "smoothing")
CLASSES = ("real",) + CORRUPTIONS
__all__ = ["EvaluatorConfig", "Evaluator", "train_evaluator", "load_evaluator", "save_evaluator", "motion_input",
           "corrupt", "CLASSES"]


@dataclass(frozen=True)
class EvaluatorConfig:
    feature_dim: int
    window: int
    num_joints: int  # joints in the input: the trajectory joint's subtree
    fps: float
    channels: int = 96  # conv width; the whole model stays near 2 MB
    latent_channels: int = 32
    embed_dim: int = 256  # the paper's (and Guo et al.'s) embedding size
    kernel: int = 3
    num_classes: int = len(CLASSES)

    @property
    def input_dim(self) -> int:  # pose + velocity + ground position + real-frame flag
        return 6 * self.num_joints + 3

    @property
    def padded_window(self) -> int:
        return int(math.ceil(self.window / 4) * 4)  # two stride-2 stages


def _edge_pad(x: torch.Tensor, pad_mask: torch.Tensor | None) -> torch.Tensor:
    """(B, T, ...) -> padded frames repeat the last real frame."""
    if pad_mask is None or not pad_mask.any():
        return x
    B, T = x.shape[:2]
    last = (~pad_mask).long().cumsum(1).argmax(1)  # (B,) index of the last real frame
    idx = torch.minimum(torch.arange(T, device=x.device)[None, :], last[:, None])
    return x[torch.arange(B)[:, None], idx]


def motion_input(features: torch.Tensor, layout: FeatureLayout, parents, fps: float,
                 pad_mask: torch.Tensor | None = None) -> torch.Tensor:
    """(B, T, F) un-normalised canonical features -> (B, T, 6 J + 3) un-normalised network input: root-relative
    joint positions (cm), joint velocities (cm/s), the trajectory joint's ground (x, z), 1 on real frames."""
    p = _edge_pad(features_to_positions(features.float(), layout, parents), pad_mask)  # (B, T, J, 3)
    B, T = p.shape[:2]
    ground = p[:, :, :1] * p.new_tensor([1.0, 0.0, 1.0])
    pose = p - ground
    vel = torch.diff(p, dim=1) * fps
    vel = torch.cat([vel[:, :1], vel], dim=1)  # frame 0 takes frame 1's velocity
    valid = torch.ones(B, T, 1, dtype=p.dtype) if pad_mask is None else (~pad_mask).to(p.dtype)[..., None]
    return torch.cat([pose.flatten(2), vel.flatten(2), p[:, :, 0, [0, 2]], valid], dim=-1).float()


class MotionEvaluatorNet(nn.Module):
    """x (B, T, C) un-normalised input (``motion_input``) -> embedding (B, E); decode (B, E) -> (B, T, C - 1)
    normalised input; classify (B, E) -> (B, K) logits over CLASSES."""

    def __init__(self, cfg: EvaluatorConfig):
        super().__init__()
        self.cfg = cfg
        C_in, C, L, k = cfg.input_dim, cfg.channels, cfg.latent_channels, cfg.kernel
        self.steps = cfg.padded_window // 4
        act, groups = nn.GELU(), 8
        self.register_buffer("input_mean", torch.zeros(C_in - 1))
        self.register_buffer("input_std", torch.ones(C_in - 1))
        self.encoder = nn.Sequential(
            nn.Conv1d(C_in, C, k, padding=k // 2), nn.GroupNorm(groups, C), act,
            nn.Conv1d(C, C, k, padding=k // 2), nn.GroupNorm(groups, C), act,
            nn.Conv1d(C, C, 4, stride=2, padding=1), nn.GroupNorm(groups, C), act,
            nn.Conv1d(C, L, 4, stride=2, padding=1), act)
        self.to_embedding = nn.Linear(L * self.steps, cfg.embed_dim)
        self.classifier = nn.Linear(cfg.embed_dim, cfg.num_classes)
        self.from_embedding = nn.Linear(cfg.embed_dim, L * self.steps)
        self.decoder = nn.Sequential(
            act, nn.ConvTranspose1d(L, C, 4, stride=2, padding=1), nn.GroupNorm(groups, C), act,
            nn.ConvTranspose1d(C, C, 4, stride=2, padding=1), nn.GroupNorm(groups, C), act,
            nn.Conv1d(C, C_in - 1, k, padding=k // 2))

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, C) input -> (B, T, C): normalised, zero on padded frames, the real-frame flag kept."""
        valid = x[..., -1:]
        return torch.cat([(x[..., :-1] - self.input_mean) / self.input_std * valid, valid], dim=-1)

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        B, T, C = x.shape
        if T != self.cfg.window or C != self.cfg.input_dim:
            raise ConfigError(f"evaluator: expects windows of {self.cfg.window} frames x {self.cfg.input_dim} "
                              f"input channels, got {T} x {C}")
        h = self.normalize(x)
        extra = self.cfg.padded_window - T
        if extra:
            h = torch.cat([h, torch.zeros(B, extra, C, dtype=h.dtype)], dim=1)
        return self.to_embedding(self.encoder(h.transpose(1, 2)).flatten(1))

    def decode(self, embedding: torch.Tensor) -> torch.Tensor:
        h = self.from_embedding(embedding).reshape(len(embedding), self.cfg.latent_channels, self.steps)
        return self.decoder(h).transpose(1, 2)[:, :self.cfg.window]

    def forward(self, x):
        e = self.embed(x)
        return e, self.decode(e), self.classifier(e)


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


# --------------------------------------------------------------------------------------- corruptions

def _random_keys(n: int, T: int, rng: np.random.Generator) -> np.ndarray:
    """A (T,) key mask within the first ``n`` (real) frames: 2 to 30 random keys, sometimes after 10 context keys."""
    mask = np.zeros(T, dtype=bool)
    k = int(rng.integers(2, max(3, min(31, n))))
    mask[rng.choice(n, size=min(k, n), replace=False)] = True
    if rng.random() < 0.3:
        mask[:min(10, n)] = True
    return mask


def _time_warp(x: torch.Tensor, n: int, rng: np.random.Generator) -> torch.Tensor:
    """(T, F): frames 0..n-1 resampled along a smooth monotone warp, speed between 1 - a and 1 + a."""
    f, a, phi = int(rng.integers(1, 4)), float(rng.uniform(0.3, 0.8)), float(rng.uniform(0, 2 * np.pi))
    u = np.arange(n) / max(n - 1, 1)
    s = np.clip((u + a * (np.sin(2 * np.pi * f * u + phi) - np.sin(phi)) / (2 * np.pi * f)) * (n - 1), 0, n - 1)
    lo = np.floor(s).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    w = torch.as_tensor(s - lo, dtype=x.dtype)[:, None]
    out = x.clone()
    out[:n] = x[lo] * (1 - w) + x[hi] * w
    return out


def _jitter(x: torch.Tensor, n: int, rng: np.random.Generator) -> torch.Tensor:
    """(T, F): i.i.d. per-frame noise on the root position (0.5 to 3 cm) and the 6D rotations."""
    noise = np.zeros(tuple(x.shape))
    noise[:n, :3] = rng.normal(0, rng.uniform(0.5, 3.0), size=(n, 3))
    noise[:n, 3:] = rng.normal(0, rng.uniform(0.01, 0.06), size=(n, x.shape[1] - 3))
    return x + torch.as_tensor(noise, dtype=x.dtype)


def _smooth(x: torch.Tensor, n: int, rng: np.random.Generator) -> torch.Tensor:
    """(T, F): frames 0..n-1 low-passed by a Gaussian of 1.5 to 4 frames (edges replicated)."""
    sigma = float(rng.uniform(1.5, 4.0))
    r = int(math.ceil(3 * sigma))
    k = torch.exp(-0.5 * (torch.arange(-r, r + 1, dtype=x.dtype) / sigma) ** 2)
    k = k / k.sum()
    seg = x[:n].T[:, None]  # (F, 1, n)
    seg = F_.pad(seg, (r, r), mode="replicate")
    out = x.clone()
    out[:n] = F_.conv1d(seg, k[None, None]).squeeze(1).T
    return out


def corrupt(x: torch.Tensor, lengths, kinds, rng: np.random.Generator, layout: FeatureLayout, parents) -> torch.Tensor:
    """(B, T, F) canonical features of real windows (``lengths`` real frames each), ``kinds`` (B,) indices into
    CORRUPTIONS -> (B, T, F) corrupted windows, re-canonicalised at frame 0 (as ``evaluate`` embeds generations)."""
    out = x.clone()
    T = x.shape[1]
    lengths, kinds = np.asarray(lengths).tolist(), np.asarray(kinds).tolist()
    for name, fn in (("interpolation", interpolation), ("zero_velocity", zero_velocity)):
        rows = [i for i, k in enumerate(kinds) if CORRUPTIONS[k] == name]
        if rows:
            mask = torch.from_numpy(np.stack([_random_keys(lengths[i], T, rng) for i in rows]))
            out[rows] = fn(x[rows], mask)
    for i, (n, kind) in enumerate(zip(lengths, kinds)):
        name = CORRUPTIONS[kind]
        if name == "time_warp":
            out[i] = _time_warp(x[i], n, rng)
        elif name == "jitter":
            out[i] = _jitter(x[i], n, rng)
        elif name == "smoothing":
            out[i] = _smooth(x[i], n, rng)
    return to_frame(out.double(), reference_frame(out, layout, parents, 0)).to(x.dtype)


# --------------------------------------------------------------------------------------- training

def _input_stats(ds, split: str = "train", max_windows: int = 2048):
    """Mean / std (floored) of the input channels (without the flag) over real frames of ``split``'s windows."""
    s, s2, n = 0.0, 0.0, 0
    seen = 0
    for b in iterate_windows(ds, split, batch_size=128):
        x = canonicalize_window(b.features.double(), b.yaw.double(), 0)
        inp = motion_input(x, ds.layout, ds.skeleton.parents, ds.fps, b.pad_mask).double()[~b.pad_mask][:, :-1]
        s, s2, n = s + inp.sum(0), s2 + (inp ** 2).sum(0), n + len(inp)
        seen += len(x)
        if seen >= max_windows:
            break
    mean = s / n
    std = torch.sqrt(torch.clamp(s2 / n - mean ** 2, min=0.0))
    return mean.float(), torch.clamp(std, min=1.0).float()  # >= 1 cm (cm/s): constant channels stay bounded


def _losses(net, x_real, x_bad, pad, labels_bad, layout, parents, fps, w_cls):
    inp = motion_input(torch.cat([x_real, x_bad]), layout, parents, fps, torch.cat([pad, pad]))
    _, rec, logits = net(inp)
    B = len(x_real)
    target = net.normalize(inp[:B])[..., :-1]
    valid = (~pad).float()[..., None]
    rec_loss = (((rec[:B] - target) ** 2) * valid).sum() / (valid.sum() * target.shape[-1])
    labels = torch.cat([torch.zeros(B, dtype=torch.long), torch.as_tensor(labels_bad, dtype=torch.long) + 1])
    cls_loss = F_.cross_entropy(logits, labels)
    return rec_loss + w_cls * cls_loss, rec_loss, cls_loss, logits, labels


def _validate(net, ds, split: str, seed: int) -> dict:
    """Reconstruction RMSE of real windows (normalised input units; cm over joint positions, globally and
    relative to the trajectory joint) and the classifier's accuracy per class (each window once per class)."""
    rng = np.random.default_rng([seed, 1])
    lay, parents = ds.layout, ds.skeleton.parents
    J = len(body_subtree(parents, lay.trajectory_joint))
    sq, n, sq_cm, sq_body, n_cm = 0.0, 0, 0.0, 0.0, 0
    correct, total = np.zeros(len(CLASSES)), np.zeros(len(CLASSES))
    net.eval()
    with torch.no_grad():
        for b in iterate_windows(ds, split, batch_size=64):
            x = canonicalize_window(b.features.double(), b.yaw.double(), 0).float()
            valid = ~b.pad_mask
            inp = motion_input(x, lay, parents, ds.fps, b.pad_mask)
            _, rec, logits = net(inp)
            target = net.normalize(inp)[..., :-1]
            err = (rec - target)[valid]
            sq, n = sq + float((err ** 2).sum()), n + err.numel()
            back = rec * net.input_std + net.input_mean  # un-normalised: pose, velocity, ground
            pose_t, pose_r = inp[..., :3 * J][valid].reshape(-1, J, 3), back[..., :3 * J][valid].reshape(-1, J, 3)
            g_t, g_r = inp[..., 6 * J:6 * J + 2][valid], back[..., 6 * J:6 * J + 2][valid]
            d_body = pose_r - pose_t
            d = d_body.clone()
            d[..., [0, 2]] += (g_r - g_t)[:, None]
            sq_cm, sq_body = sq_cm + float((d ** 2).sum()), sq_body + float((d_body ** 2).sum())
            n_cm += d.shape[0] * J
            pred = logits.argmax(-1).numpy()
            correct[0] += (pred == 0).sum()
            total[0] += len(pred)
            for c in range(len(CORRUPTIONS)):
                kinds = np.full(len(x), c)
                bad = corrupt(x.double(), b.lengths.numpy(), kinds, rng, lay, parents).float()
                _, _, lg = net(motion_input(bad, lay, parents, ds.fps, b.pad_mask))
                correct[c + 1] += (lg.argmax(-1).numpy() == c + 1).sum()
                total[c + 1] += len(x)
    if n == 0:
        return {"split": split, "windows": 0, "rmse_normalised": None, "rmse_cm": None, "rmse_body_cm": None,
                "accuracy": None}
    return {"split": split, "windows": int(len(ds.windows(split))), "rmse_normalised": math.sqrt(sq / n),
            "rmse_cm": math.sqrt(sq_cm / n_cm), "rmse_body_cm": math.sqrt(sq_body / n_cm),
            "accuracy": {c: float(correct[i] / total[i]) for i, c in enumerate(CLASSES)}}


def save_evaluator(path, net: MotionEvaluatorNet, data: dict, info: dict) -> None:
    """Write the evaluator folder atomically (a temp folder swapped into place)."""
    meta = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "config": asdict(net.cfg), "classes": CLASSES,
            "data": data, "info": info}
    weights = {k: v.detach().contiguous().cpu() for k, v in net.state_dict().items()}
    write_dir_atomic(Path(path), {"evaluator.safetensors": lambda p: save_file(weights, str(p)),
                                  "config.json": lambda p: p.write_text(json.dumps(meta, indent=1))})


def train_evaluator(data_dir, out_dir, *, steps: int = 2000, batch_size: int = 64, lr: float = 2e-3, seed: int = 0,
                    classification_weight: float = 1.0, config: EvaluatorConfig | None = None,
                    progress: bool = False) -> dict:
    """Train the evaluator on the training split of a prepared dataset (windows canonical at frame 0): each step
    ``batch_size`` real windows, each also corrupted once (a random kind of CORRUPTIONS); reconstruction of the real
    ones plus ``classification_weight`` x cross-entropy over real + corrupted. Saves it to ``out_dir`` and returns
    the summary written into its config.json (validation reconstruction error and accuracy per class)."""
    if steps < 1 or batch_size < 1:
        raise ConfigError(f"train_evaluator: steps and batch_size must be >= 1, got {steps}, {batch_size}")
    t0 = time.perf_counter()
    ds = load_dataset(data_dir)
    lay, parents = ds.layout, ds.skeleton.parents
    J = len(body_subtree(parents, lay.trajectory_joint))
    cfg = config or EvaluatorConfig(lay.feature_dim, ds.window, J, ds.fps)
    if cfg.feature_dim != lay.feature_dim or cfg.window != ds.window or cfg.num_joints != J \
            or abs(cfg.fps - ds.fps) > 1e-6:
        raise ConfigError(f"train_evaluator: config is for {cfg.feature_dim} features x {cfg.window} frames, "
                          f"{cfg.num_joints} joints at {cfg.fps:g} fps; the dataset has {lay.feature_dim} x "
                          f"{ds.window}, {J} at {ds.fps:g}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = MotionEvaluatorNet(cfg)
    mean, std = _input_stats(ds)
    net.input_mean.copy_(mean)
    net.input_std.copy_(std)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / 100) * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * s / steps))))
    from tqdm import tqdm

    rec_losses, cls_losses, accs = [], [], []
    net.train()
    for _ in tqdm(range(steps), desc="evaluator", unit="step", disable=not progress):
        b = draw_batch(ds, "train", batch_size, rng, random_yaw=False)
        x = canonicalize_window(b.features.double(), b.yaw.double(), 0)
        kinds = rng.integers(0, len(CORRUPTIONS), size=len(x))
        bad = corrupt(x, b.lengths.numpy(), kinds, rng, lay, parents)
        loss, rec, cls, logits, labels = _losses(net, x.float(), bad.float(), b.pad_mask, kinds, lay, parents,
                                                 ds.fps, classification_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        sched.step()
        rec_losses.append(rec.item())
        cls_losses.append(cls.item())
        accs.append(float((logits.argmax(-1) == labels).float().mean()))
    val = _validate(net, ds, "val" if len(ds.windows("val")) else "train", seed)
    info = {"steps": steps, "batch_size": batch_size, "lr": lr, "seed": seed,
            "classification_weight": classification_weight, "seconds": time.perf_counter() - t0,
            "final_train_mse": float(np.mean(rec_losses[-50:])), "final_train_ce": float(np.mean(cls_losses[-50:])),
            "final_train_accuracy": float(np.mean(accs[-50:])),
            "parameters": sum(p.numel() for p in net.parameters()), "validation": val, "dataset": str(data_dir)}
    net.eval()
    save_evaluator(out_dir, net, dataset_json(ds), info)
    return info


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
