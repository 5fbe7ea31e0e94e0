"""A training run's set-up, everything before its first step: the config (``resolve_config``), the processes,
the precision, the model, its EMA copy, optimiser and schedule, fresh or restored (``--resume``) or fine-tuned
from another checkpoint (``init_weights``), the dataset and what training draws from it, and the scales (the
residual scale ``fit_scale`` fits, the loss's ``position_scale``). ``start_run`` returns them as a ``TrainingRun``
for the step loop (``loop._train``).
"""

from __future__ import annotations

import copy
import dataclasses
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from kinetween.config import Config, apply_overrides, config_from_json, get_preset
from kinetween.data.dataset import (arm_columns, content_balanced_weights, dataset_mirror, draw_batch, load_dataset,
                                   phase_balanced_weights)
from kinetween.data.features import Normalizer, body_subtree, canonicalize_window
from kinetween.data.style_jitter import style_jitter
from kinetween.diffusion.conditioning import KinetweenModel, fit_residual_scale, make_condition, target_from_x0
from kinetween.diffusion.keyframes import draw_keyframe_mask, lafan_masks
from kinetween.diffusion.schedule import make_schedule
from kinetween.errors import ConfigError
from kinetween.model.denoiser import Denoiser
from kinetween.training.checkpoint import dataset_json, load_ema, load_train_state, np_rng_from_state, read_config
from kinetween.training.guards import check_model_size, resumed_best
from kinetween.training.losses import column_weights, frame_weights
from kinetween.training.objective import LAFAN_CONTEXT, _window_of
from kinetween.training.precision import choose_bf16


@dataclass(frozen=True)
class TrainingRun:
    """What ``start_run`` sets up for the step loop; ``step``, ``best_val`` and ``t_spent`` are where it starts
    (0, inf, 0 for a new run; the checkpoint's for a resumed one)."""
    config: Config  # with the dataset's feature_dim and window, and train.bf16 resolved
    dataset: object  # with the checkpoint's normaliser under keep_init_scales
    device: torch.device
    rank: int
    world: int
    rng: np.random.Generator
    model: torch.nn.Module
    ema: torch.nn.Module
    ddp: torch.nn.Module  # the model, wrapped in DistributedDataParallel when world > 1
    schedule: object
    optimizer: torch.optim.Optimizer
    step: int
    best_val: float
    t_spent: float
    residual_scale: np.ndarray | None
    data: dict  # dataset_json, saved in every checkpoint
    scored: torch.Tensor | None  # position_scale
    sampler_model: KinetweenModel  # the EMA model, for val_benchmark
    shard: np.ndarray  # this rank's training windows
    mirror: object
    weights: np.ndarray | None
    arm_cols: object
    style: object  # data.style_jitter.StyleJitter, or None
    rank_batch: int  # this rank's part of the global batch_size


def resolve_config(preset: str, overrides=(), *, resume_from=None, init_from=None, **changes) -> Config:
    """The run's Config: a preset (or, resuming, the run's own saved config) with ``--set`` overrides and the
    train fields in ``changes`` (steps, batch_size, lr, seed, bf16; None = unchanged). A resumed run keeps its own
    settings; only what is given again changes. Fine-tuning (``init_from``, a checkpoint folder) takes the
    checkpoint's model settings in place of the preset's, so its weights fit (``--set model.*`` still applies;
    ``init_weights`` refuses what would not fit)."""
    if resume_from is not None:
        cfg = apply_overrides(config_from_json(read_config(Path(resume_from) / "last")["config"]), list(overrides))
    else:
        cfg = get_preset(preset)
        if init_from is not None and (Path(init_from) / "config.json").is_file():
            cfg = replace(cfg, model=config_from_json(read_config(Path(init_from))["config"]).model)
        cfg = apply_overrides(cfg, list(overrides))
    changes = {k: v for k, v in changes.items() if v is not None}
    return replace(cfg, train=replace(cfg.train, **changes)) if changes else cfg


def start_run(config: Config, data_dir, out_dir, *, resume: bool = False, device: str = "cpu",
              progress: bool = True, val_benchmark=None, init_from=None, position_std=None) -> TrainingRun:
    """The set-up of a run of ``config`` on a prepared dataset into ``out_dir`` (the arguments are ``loop.train``'s):
    its checks, the dataset, the model, EMA, schedule and optimiser, new, fine-tuned from ``init_from`` or
    restored from ``out_dir/last`` (``resume``), what training draws from the dataset, and the scales. Writes
    nothing."""
    out_dir = Path(out_dir)
    rank, world = _distributed()
    if not resume and (out_dir / "last").exists():
        raise ConfigError(f"out_dir {out_dir}: a run is already there; pass resume=True (--resume) to continue it or choose "
                          f"another folder", param="out_dir")
    if resume and not (out_dir / "last").exists():
        raise ConfigError(f"resume: no run to resume in {out_dir} (no {out_dir / 'last'})", param="resume")
    tcfg = config.train
    if tcfg.select_on not in ("loss", "benchmark"):
        raise ConfigError(f"train.select_on: expected 'loss' or 'benchmark', got {tcfg.select_on!r}")
    if tcfg.select_on == "benchmark" and val_benchmark is None:
        raise ConfigError("train.select_on='benchmark' needs a val_benchmark function "
                          "(kinetween.evaluation.evaluate.validation_benchmark)")
    if tcfg.num_threads:
        torch.set_num_threads(tcfg.num_threads)
    dataset = load_dataset(data_dir)
    config = replace(config, model=replace(config.model, feature_dim=dataset.layout.feature_dim,
                                           window=dataset.meta["window"]))
    dev = torch.device(device)
    torch.manual_seed(tcfg.seed + rank)
    rng = np.random.default_rng([tcfg.seed, rank])
    check_model_size(config.model, device)  # counted on the meta device, before anything is allocated
    if tcfg.bf16 == "auto":  # resolved before anything is saved, so the run's config (and a resume) says which
        config = _resolve_bf16(config, dev, rank, world, progress)
        tcfg = config.train
    model = Denoiser(config.model).to(dev)
    ema = copy.deepcopy(model).eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    schedule = make_schedule(config.diffusion).to(dev)
    optimizer = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    step, best_val, t_spent = 0, float("inf"), 0.0
    residual_scale = None
    if init_from is not None and not resume:
        init_weights(model, ema, init_from, config, dataset)
        if tcfg.keep_init_scales:
            dataset, residual_scale = _init_scales(init_from, dataset)
    if resume:
        info, np_state = load_train_state(out_dir / "last", model, optimizer)
        ema.load_state_dict(load_ema(out_dir / "last"))
        if tcfg.keep_init_scales:  # the normaliser the run started with, not the dataset's
            dataset, residual_scale = _init_scales(out_dir / "last", dataset)
        else:
            scale = read_config(out_dir / "last")["data"].get("residual_scale")
            residual_scale = None if scale is None else np.asarray(scale, dtype=np.float32)
        step, best_val, t_spent = info["step"], info["best_val"], info.get("train_seconds", 0.0)
        best_val = resumed_best(out_dir, best_val)  # best/'s own score (a kill may have come before best/)
        if np_state is not None and world == 1:
            rng = np_rng_from_state(np_state)
        elif world > 1:  # only rank 0's generator is saved; the others continue on a stream of their own
            rng = np.random.default_rng([tcfg.seed, rank, step])
    ddp = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    shard = np.arange(len(dataset.windows("train")))[rank::world]
    mirror = dataset_mirror(dataset) if tcfg.mirror_prob > 0 else None
    weights = content_balanced_weights(dataset, "train", tcfg.balance_contents)
    if tcfg.balance_phases:
        weights = phase_balanced_weights(dataset, "train") * (1.0 if weights is None else weights)
        weights /= weights.sum()
    arm_cols = arm_columns(dataset) if tcfg.arm_mix_prob > 0 else None
    style = style_jitter(dataset, tcfg.style_jitter_deg) if tcfg.style_jitter_deg > 0 else None
    if tcfg.batch_size % world:
        raise ConfigError(f"batch_size: {tcfg.batch_size} is not divisible by the {world} processes", param="batch_size")
    rank_batch = tcfg.batch_size // world  # batch_size is the global batch
    if not resume and residual_scale is None:  # the same on every rank: its own seeded stream (a fine-tuning
        residual_scale = fit_scale(config, dataset, np.random.default_rng([tcfg.seed, 99]))  # run's may differ)
    data = dataset_json(dataset, residual_scale)
    scored = position_scale(config, dataset, position_std)
    sampler_model = KinetweenModel(ema, schedule, config, dataset.skeleton, dataset.layout, dataset.normalizer,
                                   dataset.fps, dataset.window, {}, residual_scale)
    return TrainingRun(config, dataset, dev, rank, world, rng, model, ema, ddp, schedule, optimizer, step, best_val,
                       t_spent, residual_scale, data, scored, sampler_model, shard, mirror, weights, arm_cols,
                       style, rank_batch)


def position_scale(config: Config, dataset, position_std) -> torch.Tensor | None:
    """(J, 3) weights of ``l_p_scored``: 1 / std per metre of each joint coordinate, with ``position_std(dataset)``
    the z-scoring of the benchmark's L2P, 0 on the joints it does not score (static ones). None when that term's
    weight is 0. Deterministic, so a resumed run recomputes the same weights."""
    if config.train.losses.l_p_scored == 0:
        return None
    if position_std is None:
        raise ConfigError("train.losses.l_p_scored > 0 needs a position_std function "
                          "(evaluation.evaluate.scored_position_std; the CLI passes it)")
    sub = body_subtree(dataset.skeleton.parents, dataset.layout.trajectory_joint)  # the joints FK gives the losses
    std = np.asarray(position_std(dataset), dtype=np.float64)[sub]
    std_m = std * dataset.meta.get("unit_to_m", 0.01)
    return torch.from_numpy(np.where(std > 1e-3, 1.0 / std_m, 0.0)).float()


def fit_scale(config: Config, dataset, rng: np.random.Generator, batches: int | None = None) -> np.ndarray | None:
    """Per-dimension std of the residual x0 - interpolation on the frames the loss scores (residual models with
    ``residual_scaling``), from ``batches`` (default ``train.scale_batches``) batches of 64 windows drawn as training
    draws them, leaving out the columns of joints a window lacks; None otherwise."""
    mcfg, tcfg = config.model, config.train
    batches = tcfg.scale_batches if batches is None else batches
    if mcfg.parameterization != "residual" or not tcfg.residual_scaling:
        return None
    residuals, weights = [], []
    present = getattr(dataset, "sequence_present", None)
    partial = present is not None and not present.all()  # some window lacks joints: per-column weights
    for i in range(batches):
        lafan = tcfg.lafan_fraction > 0 and i % 2 == 0
        batch = draw_batch(dataset, "train", 64, rng, window=_window_of(config, lafan), random_yaw=False)
        if lafan:
            mask, after = lafan_masks(batch.lengths.tolist(), LAFAN_CONTEXT, tcfg.lafan_max_gap, rng)
            pad = batch.pad_mask | after
        else:
            pad = batch.pad_mask
            mask = draw_keyframe_mask((~pad).sum(1).tolist(), batch.features.shape[1], tcfg.keyframe_mixture, rng,
                                      tcfg.max_keyframes or dataset.window // 2)
        canon = canonicalize_window(batch.features, batch.yaw, mask.float().argmax(dim=1), dataset.layout)
        cond = make_condition(mcfg, dataset.normalizer, canon, mask, pad)
        residuals.append(target_from_x0(cond, dataset.normalizer.normalize(canon)).reshape(-1, 1, canon.shape[-1]))
        w = frame_weights(mask, ~pad, "task", tcfg.extrapolation_weight)
        weights.append(column_weights(w, batch.joint_present, dataset.layout) if partial else w.reshape(-1, 1))
    return fit_residual_scale(torch.cat(residuals), torch.cat(weights))


def _distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() and os.environ.get("KINETWEEN_DEVICE") != "cpu"
                                else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


# Model settings a fine-tuning run may change: they shape no weight (the baseline curve, the key envelope and
# dropout only change what the same network is asked to do).
FINE_TUNABLE = ("baseline", "key_envelope", "key_envelope_shape", "dropout")


def _resolve_bf16(config: Config, dev, rank: int, world: int, progress: bool) -> Config:
    """``train.bf16 = "auto"`` -> true or false, measured on this machine by rank 0 (``precision.choose_bf16``) and
    shared with the other ranks, so that every process trains in the same precision."""
    flag = torch.zeros(1, dtype=torch.int64, device=dev if dev.type == "cuda" else "cpu")  # (NCCL wants the GPU)
    if rank == 0:
        m = config.model
        choice = choose_bf16(m.d_model, m.ff_dim, m.window, config.train.batch_size, dev)
        flag[0] = int(choice.bf16)
        if progress:
            print(f"precision: {choice}", flush=True)
    if world > 1:
        dist.broadcast(flag, 0)
    return replace(config, train=replace(config.train, bf16=bool(flag.item())))


def init_weights(model, ema, checkpoint, config: Config, dataset) -> None:
    """Load ``checkpoint``'s EMA weights into ``model`` and ``ema`` (fine-tuning).

    The checkpoint must have this run's model settings (but ``FINE_TUNABLE``) and skeleton (the weights would not
    fit, or mean something else); a ConfigError names the first difference."""
    checkpoint = Path(checkpoint)
    if not (checkpoint / "config.json").is_file():
        raise ConfigError(f"init: {checkpoint} is not a checkpoint folder (no config.json)")
    saved = read_config(checkpoint)
    theirs = config_from_json(saved["config"]).model
    for f in dataclasses.fields(theirs):
        a, b = getattr(theirs, f.name), getattr(config.model, f.name)
        if a != b and f.name not in FINE_TUNABLE:
            raise ConfigError(f"init: {checkpoint} has model.{f.name}={a!r}, this run model.{f.name}={b!r}; "
                              f"fine-tune with the checkpoint's model settings")
    names = saved["data"].get("skeleton", {}).get("names")
    if names is not None and list(names) != list(dataset.skeleton.names):
        raise ConfigError(f"init: {checkpoint} was trained on another skeleton than the dataset's")
    state = load_ema(checkpoint, config)
    model.load_state_dict(state)
    ema.load_state_dict(state)


def _init_scales(checkpoint, dataset):
    """``dataset`` with ``checkpoint``'s feature normaliser, and the checkpoint's residual scale (``keep_init_scales``).
    A dataset with other motion (other rigs' retargeted clips: the CMU salsa rig's hands twist where the training
    body's forearms do) would otherwise refit both, up to 10x on some columns, and the fine-tuned network would
    start from inputs and outputs that no longer mean what it learned."""
    data = read_config(Path(checkpoint))["data"]
    scale = data.get("residual_scale")
    return (replace(dataset, normalizer=Normalizer.from_json(data["normalizer"])),
            None if scale is None else np.asarray(scale, dtype=np.float32))
