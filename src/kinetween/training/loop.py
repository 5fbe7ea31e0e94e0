"""``train(config, data_dir, out_dir, resume=False)``: the training loop, top to bottom.

One process, or many under ``torchrun --nproc_per_node=N`` (DDP: gloo on CPU, NCCL on GPUs; each rank draws
from its own shard of the training windows; rank 0 logs and saves).
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import math
import os
import signal
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from kinetween.config import Config, apply_overrides, config_from_json, get_preset
from kinetween.data.dataset import (arm_columns, content_balanced_weights, dataset_mirror, draw_batch, load_dataset,
                                   phase_balanced_weights)
from kinetween.data.features import Normalizer, body_subtree, canonicalize_window, features_to_positions
from kinetween.diffusion.conditioning import (KinetweenModel, fit_residual_scale, make_condition, predict_target,
                                             target_from_x0, x0_from_target)
from kinetween.diffusion.keyframes import EXTRAPOLATING_PATTERNS, draw_keyframe_mask, lafan_masks
from kinetween.diffusion.schedule import make_schedule
from kinetween.errors import ConfigError, write_error
from kinetween.fileio import atomic_open, atomic_path
from kinetween.model.denoiser import Denoiser
from kinetween.training.checkpoint import (dataset_json, load_ema, load_train_state, np_rng_from_state, read_config,
                                          save_checkpoint)
from kinetween.training.guards import check_model_size, resumed_best
from kinetween.training.losses import LOSS_TERMS, column_weights, frame_weights, motion_losses, total_loss
from kinetween.training.precision import choose_bf16

LAFAN_CONTEXT = 10  # past frames of the LaFAN1 set-up


@dataclass
class TrainResult:
    step: int
    best_val: float
    interrupted: bool
    out_dir: Path


def lr_at(step: int, cfg) -> float:
    """Linear warm-up, then cosine decay to lr * min_lr_ratio."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = min(1.0, (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps))
    return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))


def resolve_config(preset: str, overrides=(), *, resume_from=None, **changes) -> Config:
    """The run's Config: a preset (or, resuming, the run's own saved config) with ``--set`` overrides and the
    train fields in ``changes`` (steps, batch_size, lr, seed, bf16; None = unchanged). A resumed run keeps its own
    settings; only what is given again changes."""
    if resume_from is not None:
        cfg = apply_overrides(config_from_json(read_config(Path(resume_from) / "last")["config"]), list(overrides))
    else:
        cfg = apply_overrides(get_preset(preset), list(overrides))
    changes = {k: v for k, v in changes.items() if v is not None}
    return replace(cfg, train=replace(cfg.train, **changes)) if changes else cfg


def batch_losses(model, batch, config: Config, dataset, schedule, rng: np.random.Generator,
                 generator: torch.Generator | None = None, residual_scale=None,
                 lafan: bool = False, position_scale: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Draw key frames, canonicalise, noise, denoise and score one batch. Returns the loss terms and 'loss'.

    ``lafan``: the batch is the benchmarked task (``keyframes.lafan_masks``) instead of the mixture's patterns;
    ``position_scale``: ``l_p_scored``'s (J, 3) weights (``position_scale()``; None: that term is 0)."""
    features, yaw, pad_mask = batch.features, batch.yaw, batch.pad_mask
    B, T, F = features.shape
    device = features.device
    mcfg, tcfg = config.model, config.train
    if lafan:
        keyframe_mask, after_target = lafan_masks(batch.lengths.tolist(), LAFAN_CONTEXT, T - LAFAN_CONTEXT - 1, rng)
        pad_mask = pad_mask | after_target.to(device)
        keyframe_mask, extrapolate = keyframe_mask.to(device), torch.zeros(B, device=device)
    else:
        keyframe_mask, patterns = draw_keyframe_mask((~pad_mask).sum(1).tolist(), T, tcfg.keyframe_mixture, rng,
                                                     tcfg.max_keyframes or T // 2, return_patterns=True)
        keyframe_mask = keyframe_mask.to(device)
        extrapolate = torch.tensor([tcfg.extrapolation_weight if p in EXTRAPOLATING_PATTERNS else 0.0
                                    for p in patterns], device=device)
    valid = ~pad_mask
    reference = keyframe_mask.float().argmax(dim=1)  # the first key frame canonicalises the window
    canon = canonicalize_window(features, yaw, reference, dataset.layout)  # (B, T, F) un-normalised
    norm = dataset.normalizer
    x0 = norm.normalize(canon)
    cond = make_condition(mcfg, norm, canon, keyframe_mask, pad_mask, residual_scale)
    target = target_from_x0(cond, x0)
    t = schedule.sample_timesteps(B, generator, device=device)
    noise = torch.randn(target.shape, generator=generator, device=device)
    x_t = schedule.add_noise(target, noise, t)
    x0_pred = x0_from_target(cond, predict_target(model, cond, x_t, t, bf16=tcfg.bf16))
    pred_feats = norm.denormalize(x0_pred)
    unit = dataset.meta.get("unit_to_m", 0.01)
    parents = dataset.skeleton.parents
    pos_pred = features_to_positions(pred_feats, dataset.layout, parents) * unit
    pos_true = features_to_positions(canon, dataset.layout, parents) * unit
    weights = frame_weights(keyframe_mask, valid, tcfg.loss_frames, extrapolate)
    terms = motion_losses(x0_pred, x0, pos_pred, pos_true, pred_feats[..., 3:], canon[..., 3:], keyframe_mask, valid,
                          weights, None if position_scale is None else position_scale.to(device),
                          getattr(batch, "joint_present", None), dataset.layout, parents)
    terms["loss"] = total_loss(terms, tcfg.losses)
    return terms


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


def _window_of(config: Config, lafan: bool) -> int | None:
    return LAFAN_CONTEXT + config.train.lafan_max_gap + 1 if lafan else None


def _distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() and os.environ.get("KINETWEEN_DEVICE") != "cpu"
                                else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def _plot(csv_path: Path, png_path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(csv_path.open()))
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    steps = [int(r["step"]) for r in rows]
    ax.plot(steps, [float(r["loss"]) for r in rows], lw=0.6, alpha=0.6, label="train loss")
    val = [(int(r["step"]), float(r["val_loss"])) for r in rows if r["val_loss"]]
    if val:
        ax.plot(*zip(*val), "o-", ms=3, label="validation loss (EMA)")
    ax.set_xlabel("step"), ax.set_ylabel("weighted sum of the RMSE terms"), ax.set_yscale("log"), ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    try:
        with atomic_path(png_path, ".png") as tmp:  # savefig goes by the extension
            fig.savefig(tmp)
    except OSError as err:  # a full disk: named, the run's checkpoints untouched
        raise write_error(png_path, err) from None
    finally:
        plt.close(fig)


def _append_row(csv_path: Path, fields: list[str], row: dict) -> None:
    try:
        with csv_path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=fields).writerow(row)
    except OSError as err:
        raise write_error(csv_path, err) from None


def train(config: Config, data_dir, out_dir, *, resume: bool = False, device: str = "cpu",
          progress: bool = True, stop_after: int | None = None, val_benchmark=None, init_from=None,
          position_std=None) -> TrainResult:
    """``_train`` (below) with the run folder locked (a second run on it is refused, naming the process that holds
    it) and what a killed save left behind repaired first: a checkpoint swap cut between its renames is completed
    from ``.last.old``, stale ``.last.tmp*`` folders are removed; the only good checkpoint is never deleted."""
    from kinetween.fileio import RunLock, recover_dir

    if not isinstance(config.train.steps, int) or config.train.steps < 1:
        raise ConfigError(f"train.steps: must be >= 1, got {config.train.steps!r}")
    if stop_after is not None and stop_after < 1:
        raise ConfigError(f"stop_after: must be >= 1, got {stop_after!r}")
    rank = int(os.environ.get("RANK", "0"))
    if rank != 0:  # rank 0 holds the lock for the whole group
        return _train(config, data_dir, out_dir, resume=resume, device=device, progress=progress,
                      stop_after=stop_after, val_benchmark=val_benchmark, init_from=init_from,
                      position_std=position_std)
    handler = signal.getsignal(signal.SIGINT)
    try:
        with RunLock(out_dir) as lock:
            for name in ("last", "best"):
                recover_dir(Path(out_dir) / name, locked=True)
            try:
                return _train(config, data_dir, out_dir, resume=resume, device=device, progress=progress,
                              stop_after=stop_after, val_benchmark=val_benchmark, init_from=init_from,
                              position_std=position_std)
            except BaseException:
                lock.discard_if_new()  # a new run that failed before any checkpoint (a full disk) leaves nothing
                raise
    finally:
        signal.signal(signal.SIGINT, handler)  # also when the final save failed (a full disk)


def _train(config: Config, data_dir, out_dir, *, resume: bool = False, device: str = "cpu",
           progress: bool = True, stop_after: int | None = None, val_benchmark=None, init_from=None,
           position_std=None) -> TrainResult:
    """Train ``config`` on a prepared dataset into ``out_dir``. ``stop_after`` ends this run after that many
    steps as an interruption would (for tests of resuming).

    ``init_from``: a checkpoint folder to fine-tune (``init_weights``): the run starts at step 0 from that
    checkpoint's EMA weights with a new optimizer, learning-rate schedule and residual scale (ignored when resuming:
    the run's own checkpoint has them).

    ``val_benchmark(model: KinetweenModel, dataset) -> {"score": float, ...}`` scores the EMA model on the task
    (``evaluation.evaluate.validation_benchmark``); it is required when ``train.select_on`` is "benchmark" (it is
    passed in, rather than imported, because evaluation sits above training in the pipeline).
    ``position_std(dataset) -> (J, 3)``: the std behind the benchmark's L2P z-scoring
    (``evaluation.evaluate.scored_position_std``), passed in for the same reason; required when
    ``train.losses.l_p_scored`` > 0."""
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
    if tcfg.batch_size % world:
        raise ConfigError(f"batch_size: {tcfg.batch_size} is not divisible by the {world} processes", param="batch_size")
    rank_batch = tcfg.batch_size // world  # batch_size is the global batch
    if not resume and residual_scale is None:  # the same on every rank: its own seeded stream (a fine-tuning
        residual_scale = fit_scale(config, dataset, np.random.default_rng([tcfg.seed, 99]))  # run's may differ)
    data = dataset_json(dataset, residual_scale)
    scored = position_scale(config, dataset, position_std)
    sampler_model = KinetweenModel(ema, schedule, config, dataset.skeleton, dataset.layout, dataset.normalizer,
                                   dataset.fps, dataset.window, {}, residual_scale)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / "log.csv"
    fields = ["step", "lr", "loss", *LOSS_TERMS, "val_loss", *[f"val_{k}" for k in LOSS_TERMS], "val_score",
              "val_ratio_5", "val_ratio_15", "val_ratio_30", "val_pop", "val_pop_keys", "steps_per_s", "elapsed_s"]
    if rank == 0:
        _start_log(csv_path, fields)

    stop = {"flag": False}
    previous = signal.signal(signal.SIGINT, lambda *_: stop.update(flag=True))

    def info(extra=None):
        return {"step": step, "best_val": best_val, "train_seconds": t_spent, "world_size": world,
                "parameters": model.num_parameters(), **(extra or {})}

    def save(name, with_state):
        kw = dict(model_state=model.state_dict(), optimizer=optimizer, np_rng=rng) if with_state else {}
        save_checkpoint(out_dir / name, config=config, data=data, ema_state=ema.state_dict(), info=info(), **kw)

    bar = tqdm(total=tcfg.steps, initial=step, disable=not progress or rank != 0, desc="train", unit="step",
               dynamic_ncols=True)
    last_save, t0, window_t, window_steps = time.time(), time.time(), time.time(), 0
    try:
        while step < tcfg.steps and not stop["flag"]:
            for g in optimizer.param_groups:
                g["lr"] = lr_at(step, tcfg)
            ddp.train()
            lafan = bool(rng.random() < tcfg.lafan_fraction)
            batch = _to(draw_batch(dataset, "train", rank_batch, rng, window=_window_of(config, lafan),
                                   random_yaw=tcfg.random_yaw, subset=shard, time_warp=tcfg.time_warp,
                                   time_warp_prob=tcfg.time_warp_prob, mirror=mirror,
                                   mirror_prob=tcfg.mirror_prob, weights=weights,
                                   arm_mix_prob=tcfg.arm_mix_prob, arm_cols=arm_cols), dev)
            terms = batch_losses(ddp, batch, config, dataset, schedule, rng, residual_scale=residual_scale,
                                 lafan=lafan, position_scale=scored)
            optimizer.zero_grad(set_to_none=True)
            terms["loss"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip)
            optimizer.step()
            with torch.no_grad():
                for e, p in zip(ema.parameters(), model.parameters()):
                    e.lerp_(p, 1.0 - tcfg.ema_decay)
            step += 1
            window_steps += 1
            if stop_after is not None and step >= stop_after:
                stop["flag"] = True
            if world > 1:  # every rank stops at the same step, or the others would wait on it forever
                flag = torch.tensor([float(stop["flag"])], device=dev)
                dist.all_reduce(flag)
                stop["flag"] = bool(flag.item() > 0)
            bar.update(1)
            now = time.time()
            row = None
            if rank == 0 and (step % tcfg.log_every == 0 or step % tcfg.eval_every == 0 or step == tcfg.steps):
                rate = window_steps / max(now - window_t, 1e-9)
                window_t, window_steps = now, 0
                row = {"step": step, "lr": f"{optimizer.param_groups[0]['lr']:.3g}",
                       **{k: f"{terms[k].item():.5f}" for k in ("loss", *LOSS_TERMS)}, "steps_per_s": f"{rate:.3f}",
                       "elapsed_s": f"{t_spent + now - t0:.1f}"}
                bar.set_postfix(loss=f"{terms['loss'].item():.4f}", sps=f"{rate:.2f}")
            if rank == 0 and (step % tcfg.eval_every == 0 or step == tcfg.steps):
                val = validate(ema, config, dataset, schedule, dev, residual_scale, scored)
                row = row or {"step": step}
                row.update(val_loss=f"{val['loss']:.5f}", **{f"val_{k}": f"{val[k]:.5f}" for k in LOSS_TERMS})
                score = val["loss"]
                if tcfg.select_on == "benchmark":
                    bench = val_benchmark(sampler_model, dataset)
                    score = bench["score"]
                    row.update({f"val_{k}": f"{v:.4f}" for k, v in bench.items() if f"val_{k}" in fields})
                if score < best_val:
                    best_val = score
                    t_spent += time.time() - t0
                    t0 = time.time()
                    if not (out_dir / "last").exists():  # last/ first: a kill at any instant leaves a run to resume
                        save("last", with_state=True)
                        last_save = time.time()
                    save("best", with_state=False)
            if row is not None:
                _append_row(csv_path, fields, row)
            if rank == 0 and (time.time() - last_save > 60 * tcfg.checkpoint_minutes):
                t_spent += time.time() - t0
                t0 = time.time()
                save("last", with_state=True)
                _plot(csv_path, out_dir / "loss.png")
                last_save = time.time()
    finally:
        bar.close()
        if rank == 0:
            t_spent += time.time() - t0
            t0 = time.time()
            save("last", with_state=True)
            _plot(csv_path, out_dir / "loss.png")
        signal.signal(signal.SIGINT, previous)
        if world > 1:
            dist.barrier()
    return TrainResult(step, best_val, stop["flag"], out_dir)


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


def _start_log(csv_path: Path, fields: list[str]) -> None:
    """Create the run's log.csv, or bring an older one's header up to ``fields`` (a resumed run of an older
    version): the rows are rewritten under the new header, columns it lacks left empty."""
    if not csv_path.exists():
        try:
            with csv_path.open("w", newline="") as f:
                csv.writer(f).writerow(fields)
        except OSError as err:
            raise write_error(csv_path, err) from None
        return
    try:
        with csv_path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
            f.seek(0)
            header = next(csv.reader(f), [])
    except (UnicodeDecodeError, csv.Error) as err:
        raise ConfigError(f"{csv_path}: not this run's CSV log ({type(err).__name__}: {' '.join(str(err).split())[:120]}); "
                          "move it away to resume (the checkpoints are untouched)") from None
    if header == fields:
        return
    with atomic_open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields + [h for h in header if h not in fields])
        w.writeheader()
        w.writerows(rows)


def _to(batch, device):
    for name in ("features", "yaw", "pad_mask", "lengths", "joint_present"):
        if getattr(batch, name) is not None:
            setattr(batch, name, getattr(batch, name).to(device))
    return batch


@torch.no_grad()
def validate(model, config: Config, dataset, schedule, device, residual_scale=None,
             position_scale: torch.Tensor | None = None) -> dict[str, float]:
    """Mean loss terms on a fixed set of validation batches (same key frames, steps and noise every time)."""
    split = "val" if len(dataset.windows("val")) else "train"
    rng = np.random.default_rng(12345)
    gen = torch.Generator(device=device).manual_seed(12345)
    model.eval()
    sums: dict[str, float] = {}
    n = config.train.eval_batches
    for _ in range(n):
        batch = _to(draw_batch(dataset, split, config.train.batch_size, rng, random_yaw=False), device)
        terms = batch_losses(model, batch, config, dataset, schedule, rng, gen, residual_scale,
                             position_scale=position_scale)
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + v.item() / n
    return sums
