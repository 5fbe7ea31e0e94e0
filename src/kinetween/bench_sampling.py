"""``kinetween bench``'s sampling section: seconds per 75-frame in-between for each model, sampler, step count, batch
and dtype, and the GFLOP/s achieved; cells too slow to run within the plan's budget are extrapolated from fewer
steps. Models without a checkpoint get random weights (speed does not depend on them)."""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING

import torch

from kinetween.assets import SAMPLE_CLIP
from kinetween.bench_timing import timed

if TYPE_CHECKING:
    from kinetween.bench import BenchPlan

WINDOW = 75
KEYS = list(range(10)) + list(range(WINDOW - 10, WINDOW))  # 10 context frames each side, as in LaFAN1 tests


def random_model(preset: str, dataset):
    """A KinetweenModel of preset ``preset`` with random weights and ``dataset``'s skeleton and statistics."""
    from kinetween.config import get_preset
    from kinetween.diffusion.schedule import make_schedule
    from kinetween.model.denoiser import Denoiser
    from kinetween.diffusion.conditioning import KinetweenModel

    cfg = get_preset(preset)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, feature_dim=dataset.layout.feature_dim,
                                                             window=dataset.window))
    torch.manual_seed(0)
    den = Denoiser(cfg.model).eval()
    return KinetweenModel(den, make_schedule(cfg.diffusion), cfg, dataset.skeleton, dataset.layout,
                          dataset.normalizer, dataset.fps, dataset.window, {})


def _sampling_models(plan: BenchPlan, dataset, checkpoint, notes: list) -> dict:
    from kinetween.api import SHIPPED_MODEL, load_model

    models = {}
    for name in dict.fromkeys(plan.sample_models):
        if name != "shipped":
            models[name] = (random_model(name, dataset), f"{name} (random weights)")
        elif checkpoint is not None or (SHIPPED_MODEL / "config.json").exists():
            models[name] = (load_model(checkpoint), f"{'checkpoint' if checkpoint else 'shipped'} (trained)")
        else:
            notes.append(f"no shipped model at {SHIPPED_MODEL}: 'shipped' rows use the small preset with random "
                         "weights (same speed)")
            models[name] = (random_model("small", dataset), "small (random; no shipped model)")
    return models


def _estimate(points: dict, steps: int) -> float:
    """Seconds for ``steps`` from the measured {steps: seconds}: a line through the two largest step counts
    past the warm-up (time = overhead + steps x per-step), else in proportion to the one point there is."""
    real = sorted(points.items())[1:] if len(points) > 1 else list(points.items())
    (s1, t1), (s2, t2) = ([(0, 0.0)] + real)[-2:]
    if t2 <= t1:  # noise: fall back to proportional
        s1, t1 = 0, 0.0
    per_step = (t2 - t1) / (s2 - s1)
    return max(t2 - per_step * s2, 0.0) + per_step * steps


def bench_sampling(plan: BenchPlan, dataset, checkpoint, notes: list, print_fn=None) -> list[dict]:
    """Seconds per 75-frame in-between (``inbetween_clip``, key frames 0-9 and 65-74 of a shipped clip)."""
    from kinetween.api import inbetween_clip, load_bvh
    from kinetween.diffusion.samplers import make_sampler
    from kinetween.sampling.inbetween import SampleConfig

    clip = load_bvh(SAMPLE_CLIP)
    rows = []
    for name, (model, label) in _sampling_models(plan, dataset, checkpoint, notes).items():
        params = model.denoiser.num_parameters()
        num_train = model.schedule.num_steps
        for s in plan.samplers:
            make_sampler(s, model.schedule)  # first-use imports (diffusers for dpmsolver) stay out of the timings
        for dtype in ("fp32", "bf16") if name in plan.bf16_models else ("fp32",):
            samplers = plan.samplers if dtype == "fp32" else plan.samplers[:1]
            for batch in plan.batches if dtype == "fp32" else [b for b in plan.batches if b in plan.bf16_batches]:

                def run(sampler, steps):
                    cfg = SampleConfig(sampler=sampler, num_inference_steps=steps, bf16=dtype == "bf16")
                    with torch.inference_mode():
                        inbetween_clip(model, clip, KEYS, length=WINDOW, num_samples=batch, seed=0, config=cfg)

                t0 = time.perf_counter()
                run(samplers[0], 1)  # warm-up; its time (first-call costs included) is the first estimate
                points = {1: time.perf_counter() - t0}  # steps -> seconds measured in this group
                for steps in sorted(set(plan.steps)):
                    if steps > num_train:
                        note = f"{label}: {steps} steps skipped (its schedule has T = {num_train})"
                        notes.extend([note] if note not in notes else [])
                        continue
                    for sampler in samplers:
                        est = _estimate(points, steps)
                        row = {"model": name, "label": label, "params": params, "dtype": dtype, "batch": batch,
                               "sampler": sampler, "steps": steps, "estimated": est > plan.cell_budget_s}
                        if row["estimated"]:
                            row.update(seconds=est, runs=0)
                        else:
                            n = max(1, min(plan.repeats, int(plan.cell_budget_s / est)))
                            t = timed(lambda: run(sampler, steps), n)
                            row.update(seconds=t["median"], runs=n)
                            points[steps] = t["median"]
                        row["gflop"] = steps * model.denoiser.flops_per_forward(batch, WINDOW) / 1e9
                        row["gflops"] = row["gflop"] / row["seconds"]
                        rows.append(row)
                        if print_fn:
                            print_fn(f"  sampling {label} {dtype} batch {batch} {sampler} {steps} steps: "
                                     f"{'~' if row['estimated'] else ''}{row['seconds']:.3f} s")
    return rows
