"""Training speed for ``kinetween bench``: steps per second of ``batch_losses`` + backward + AdamW for each config
and dtype, in one process or in 2 DDP processes (gloo, one thread each).

Run as ``python -m kinetween.bench_training SPEC OUT`` it is the DDP worker that ``bench_training`` starts under
``torch.distributed.run``; rank 0 writes the timings to OUT as JSON.
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from kinetween.assets import PACKAGE
from kinetween.errors import KinetweenError
from kinetween.fileio import atomic_open


def train_cell(dataset, name: str, dtype: str, batch: int, steps: int, budget_s: float = float("inf"),
               rank: int = 0, world: int = 1) -> dict:
    """Time up to ``steps`` training steps (batch_losses + backward + AdamW) after one warm-up step, as many as
    the warm-up's time says fit in ``budget_s``; a warm-up longer than the budget is the measurement itself
    (``warmup_only``: first-call costs are small next to such a step). ``batch`` is the global batch; under DDP
    (world > 1) each rank takes its share, and the all-reduce makes the ranks wait for each other."""
    import torch.distributed as dist

    from kinetween.config import get_preset
    from kinetween.data.dataset import draw_batch
    from kinetween.diffusion.schedule import make_schedule
    from kinetween.model.denoiser import Denoiser
    from kinetween.training.objective import batch_losses

    cfg = get_preset(name)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, feature_dim=dataset.layout.feature_dim,
                                                             window=dataset.window),
                              train=dataclasses.replace(cfg.train, bf16=dtype == "bf16"))
    torch.manual_seed(0)
    model = Denoiser(cfg.model).train()
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    schedule = make_schedule(cfg.diffusion)
    rng = np.random.default_rng([0, rank])
    shard = np.arange(len(dataset.windows("train")))[rank::world]
    times, i = [], 0
    while i <= steps:
        b = draw_batch(dataset, "train", batch // world, rng, subset=shard)
        if world > 1:
            dist.barrier()
        t0 = time.perf_counter()
        loss = batch_losses(net, b, cfg, dataset, schedule, rng)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i:
            times.append(time.perf_counter() - t0)
        else:
            warm = torch.tensor([time.perf_counter() - t0], dtype=torch.float64)
            if world > 1:
                dist.all_reduce(warm, op=dist.ReduceOp.MAX)  # every rank must run the same number of steps
            steps = min(steps, int(budget_s / float(warm)))
            if steps == 0:
                times.append(float(warm))
        i += 1
    sec = statistics.median(times)
    gflop = 3 * model.flops_per_forward(batch, dataset.window) / 1e9
    return {"config": name, "params": model.num_parameters(), "dtype": dtype, "procs": world,
            "threads": torch.get_num_threads(), "batch": batch, "steps_per_s": 1 / sec, "windows_per_s": batch / sec,
            "seconds_per_step": sec, "runs": len(times), "warmup_only": steps == 0, "gflop_per_step": gflop,
            "gflops": gflop / sec}


def _train_ddp(data_dir: Path, cells: list, steps: int, budget_s: float, tmp: Path) -> list[dict]:
    """Run the cells in 2 processes (gloo, one thread each) under torch.distributed.run; one launch for all."""
    spec, out = tmp / "ddp_spec.json", tmp / "ddp_out.json"
    spec.write_text(json.dumps({"data": str(data_dir), "cells": cells, "steps": steps, "budget_s": budget_s}))
    env = dict(os.environ, OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(PACKAGE.parent), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m",
           "kinetween.bench_training", str(spec), str(out)]
    for attempt in range(2):  # a launch can fail for reasons of the moment (rendezvous, a port taken): once more
        try:
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=3600)
        except subprocess.TimeoutExpired:
            raise KinetweenError("bench: the 2-process training run did not finish within an hour") from None
        if proc.returncode == 0 and out.exists():
            break
    if proc.returncode or not out.exists():
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        raise KinetweenError(f"bench: the 2-process training run failed ({proc.returncode}): {' | '.join(tail)}")
    return json.loads(out.read_text())


def bench_training(plan, data_dir: Path, tmp: Path, notes: list, print_fn=None) -> list[dict]:
    from kinetween.data.dataset import load_dataset

    dataset = load_dataset(data_dir)
    cells = [(c, d, plan.train_batch[c]) for c in plan.train_configs for d in plan.train_dtypes]
    rows = []
    if 1 in plan.train_procs:
        for c, d, b in cells:
            rows.append(train_cell(dataset, c, d, b, plan.train_steps, plan.train_budget_s))
            if print_fn:
                print_fn(f"  training {c} {d} 1 process: {rows[-1]['steps_per_s']:.3g} steps/s")
    if 2 in plan.train_procs:
        try:
            rows += _train_ddp(data_dir, cells, plan.train_steps, plan.train_budget_s, tmp)
        except KinetweenError as err:  # a failed launch loses its rows, not the rest of the report
            notes.append(str(err))
    return rows


def _worker(spec_path: str, out_path: str) -> None:
    import torch.distributed as dist

    from kinetween.data.dataset import load_dataset

    torch.set_num_threads(1)
    dist.init_process_group("gloo")
    rank, world = dist.get_rank(), dist.get_world_size()
    spec = json.loads(Path(spec_path).read_text())
    dataset = load_dataset(spec["data"])
    rows = [train_cell(dataset, c, d, b, spec["steps"], spec["budget_s"], rank, world) for c, d, b in spec["cells"]]
    if rank == 0:
        with atomic_open(out_path) as f:
            json.dump(rows, f)
    dist.barrier()
    dist.destroy_process_group()


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit("usage: python -m torch.distributed.run --nproc_per_node=2 -m kinetween.bench_training SPEC OUT")
    _worker(*sys.argv[1:])
