"""Training the evaluator (``train_evaluator``): real windows of a prepared dataset's training split, each also
corrupted once; reconstruction of the real ones plus cross-entropy over real and corrupted; validated by
reconstruction error and accuracy per class, then saved as an evaluator folder."""

from __future__ import annotations

import math
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F_

from kinetween.data.dataset import draw_batch, iterate_windows, load_dataset
from kinetween.data.features import body_subtree, canonicalize_window
from kinetween.errors import ConfigError
from kinetween.evaluation.evaluator_corruptions import CLASSES, CORRUPTIONS, corrupt
from kinetween.evaluation.evaluator_folder import save_evaluator
from kinetween.evaluation.evaluator_net import EvaluatorConfig, MotionEvaluatorNet, motion_input
from kinetween.training.checkpoint import dataset_json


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
