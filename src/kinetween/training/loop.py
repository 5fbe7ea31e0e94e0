"""``train(config, data_dir, out_dir, resume=False)``: the training loop, top to bottom.

One process, or many under ``torchrun --nproc_per_node=N`` (DDP: gloo on CPU, NCCL on GPUs; each rank draws
from its own shard of the training windows; rank 0 logs and saves). The run's set-up is ``setup.start_run``,
one batch's loss ``objective.batch_losses``, the log ``runlog``.
"""

from __future__ import annotations

import math
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from tqdm import tqdm

from kinetween.config import Config
from kinetween.data.dataset import draw_batch
from kinetween.errors import ConfigError
from kinetween.training.checkpoint import save_checkpoint
from kinetween.training.losses import LOSS_TERMS
from kinetween.training.objective import _to, _window_of, batch_losses, validate
from kinetween.training.runlog import _append_row, _plot, _start_log
from kinetween.training.setup import start_run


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


def train(config: Config, data_dir, out_dir, *, resume: bool = False, device: str = "cpu",
          progress: bool = True, stop_after: int | None = None, val_benchmark=None, init_from=None,
          position_std=None) -> TrainResult:
    """``_train`` (below) with the run folder locked (a second run on it is refused, naming the process that holds
    it) and what a killed save left behind repaired first: a checkpoint swap cut between its renames is completed
    from ``.last.old``, stale ``.last.tmp*`` folders are removed; the only good checkpoint is never deleted."""
    from kinetween.folderio import RunLock, recover_dir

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

    ``init_from``: a checkpoint folder to fine-tune (``setup.init_weights``): the run starts at step 0 from that
    checkpoint's EMA weights with a new optimizer, learning-rate schedule and residual scale (ignored when resuming:
    the run's own checkpoint has them).

    ``val_benchmark(model: KinetweenModel, dataset) -> {"score": float, ...}`` scores the EMA model on the task
    (``evaluation.evaluate.validation_benchmark``); it is required when ``train.select_on`` is "benchmark" (it is
    passed in, rather than imported, because evaluation sits above training in the pipeline).
    ``position_std(dataset) -> (J, 3)``: the std behind the benchmark's L2P z-scoring
    (``evaluation.evaluate.scored_position_std``), passed in for the same reason; required when
    ``train.losses.l_p_scored`` > 0."""
    out_dir = Path(out_dir)
    run = start_run(config, data_dir, out_dir, resume=resume, device=device, progress=progress,
                    val_benchmark=val_benchmark, init_from=init_from, position_std=position_std)
    config, dataset, dev, rank, world, rng = run.config, run.dataset, run.device, run.rank, run.world, run.rng
    model, ema, ddp, schedule, optimizer = run.model, run.ema, run.ddp, run.schedule, run.optimizer
    step, best_val, t_spent = run.step, run.best_val, run.t_spent
    residual_scale, data, scored, sampler_model = run.residual_scale, run.data, run.scored, run.sampler_model
    shard, mirror, weights, arm_cols, rank_batch = run.shard, run.mirror, run.weights, run.arm_cols, run.rank_batch
    style = run.style
    tcfg = config.train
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
                                   arm_mix_prob=tcfg.arm_mix_prob, arm_cols=arm_cols, style=style), dev)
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
