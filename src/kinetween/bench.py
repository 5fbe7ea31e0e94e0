"""``kinetween bench``: how fast sampling, training, BVH parsing, ``prepare``, start-up and ``kinetween serve`` run
on this machine.

``run_bench(plan)`` returns a JSON-ready dict (medians of several runs, with the machine they came from);
``format_report`` turns it into the table the CLI prints. Speed does not depend on the weights, so models
without a checkpoint get random ones. Other processes on the machine slow every figure: the report records the
load average at the start and end, and figures taken under load are not comparable with idle ones.

The sections are measured in ``kinetween.bench_sampling``, ``kinetween.bench_data`` (parse, prepare),
``kinetween.bench_training`` (its DDP worker runs under ``torch.distributed.run``), ``kinetween.bench_server``
(start-up, server) and ``kinetween.bench_retarget`` (an in-between on another rig against the same request on the
body); ``kinetween.bench_timing`` has the timing helpers and ``kinetween.bench_report`` the table. Their public
names are importable from here too.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from kinetween.assets import CLIPS
from kinetween.bench_data import PARSE_SAMPLE, build_large_file, parse_speed, prepare_speed  # noqa: F401
from kinetween.bench_report import format_report  # noqa: F401
from kinetween.bench_sampling import KEYS, WINDOW, bench_sampling, random_model  # noqa: F401
from kinetween.bench_timing import cpu_busy, machine_info, timed  # noqa: F401
from kinetween.errors import ConfigError
from kinetween.fileio import write_text_atomic

SECTIONS = ("sampling", "training", "parse", "prepare", "startup", "server", "retarget")


@dataclass(frozen=True)
class BenchPlan:
    """What to measure. ``sample_models``: "shipped" (the shipped model, or --checkpoint; a random-weight small
    preset when there is none) or a preset name (random weights). Cells whose one run would exceed
    ``cell_budget_s`` (estimated from the fewer-step cells before them) are extrapolated, flagged "estimated"."""

    sections: tuple = SECTIONS
    sample_models: tuple = ("shipped", "paper")
    samplers: tuple = ("ddim", "ddpm", "paper", "dpmsolver")
    steps: tuple = (300, 50, 20, 10, 5)
    batches: tuple = (1, 32)
    bf16_models: tuple = ("shipped",)  # also timed under bf16 autocast (first sampler only: cost is per step)
    bf16_batches: tuple = (1, 32)
    train_configs: tuple = ("tiny", "small", "paper")
    train_dtypes: tuple = ("fp32", "bf16")
    train_procs: tuple = (1, 2)
    train_batch: dict = field(default_factory=lambda: {"tiny": 16, "small": 64, "paper": 16})
    train_steps: int = 5  # timed steps per cell at most, after one warm-up step
    train_budget_s: float = 30.0  # fewer timed steps when the warm-up says they would take longer (see train_cell)
    repeats: int = 3
    cell_budget_s: float = 20.0
    parse_mb: float = 5.0
    parse_runs: int = 7
    server_requests: int = 20  # timed round trips of kinetween serve (bench_server.py); start-up runs: repeats
    server_clients: tuple = (1, 4, 16)  # clients sending at once, for the throughput
    retarget_repeats: int = 9  # runs of each retarget cell (bench_retarget.py)
    rig_clip: str | None = None  # its clip of another rig (None: bench_retarget.default_rig_clip)


QUICK = BenchPlan(sample_models=("shipped",), steps=(20, 5), bf16_batches=(1,), train_configs=("tiny", "small"),
                  train_procs=(1,), train_batch={"tiny": 16, "small": 16}, train_steps=3, train_budget_s=4.0,
                  cell_budget_s=6.0, parse_mb=2.0, parse_runs=3, repeats=3, server_requests=10,
                  server_clients=(1, 4), retarget_repeats=5)


def check_plan(plan: BenchPlan) -> BenchPlan:
    from kinetween.config import PRESETS
    from kinetween.diffusion.samplers import SAMPLERS

    def bad(what, items, allowed):
        wrong = [i for i in items if i not in allowed]
        if wrong:
            raise ConfigError(f"bench: unknown {what} {wrong[0]!r}; choose from {', '.join(map(str, allowed))}")

    bad("section", plan.sections, SECTIONS)
    bad("sampler", plan.samplers, tuple(SAMPLERS))
    bad("model", plan.sample_models + plan.bf16_models, ("shipped", *PRESETS))
    bad("training config", plan.train_configs, tuple(PRESETS))
    bad("dtype", plan.train_dtypes, ("fp32", "bf16"))
    bad("process count", plan.train_procs, (1, 2))
    for what, values in (("step count", plan.steps), ("batch", plan.batches),
                         ("training steps", [plan.train_steps]), ("repeats", [plan.repeats]),
                         ("server request count", [plan.server_requests]),
                         ("retarget repeats", [plan.retarget_repeats]),
                         ("server client count", plan.server_clients)):
        if not values or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in values):
            raise ConfigError(f"bench: every {what} must be a positive integer, got {list(values)}")
    for name in plan.train_configs:
        b = plan.train_batch.get(name)
        if isinstance(b, bool) or not isinstance(b, int) or b < 1 or (2 in plan.train_procs and b % 2):
            raise ConfigError(f"bench: training batch for {name!r} must be a positive integer, even for 2 "
                              f"processes, got {b!r}")
    return plan


def run_bench(plan: BenchPlan = BenchPlan(), checkpoint=None, print_fn=None) -> dict:
    """Measure every section of ``plan``; returns {"machine", "plan", "notes", "sampling", "training", "parse",
    "prepare", "seconds"} (sections not in the plan are absent). ``print_fn`` gets progress lines."""
    from kinetween.data.dataset import load_dataset
    from kinetween.data.prepare import prepare

    check_plan(plan)
    t0 = time.perf_counter()
    result = {"machine": machine_info(), "plan": dataclasses.asdict(plan), "notes": []}
    notes = result["notes"]
    busy = result["machine"]["busy_start"]
    if busy is not None and busy > 0.1:
        notes.append(f"other processes kept {busy:.0%} of the CPUs busy at the start: these are not "
                     "idle-machine figures")
    with tempfile.TemporaryDirectory(prefix="kinetween-bench-") as tmp:
        tmp = Path(tmp)
        if {"sampling", "training"} & set(plan.sections):
            prepare([CLIPS], tmp / "data", workers=1, progress=False)
            dataset = load_dataset(tmp / "data")
        if "sampling" in plan.sections:
            result["sampling"] = bench_sampling(plan, dataset, checkpoint, notes, print_fn)
        if "training" in plan.sections:
            from kinetween.bench_training import bench_training

            result["training"] = bench_training(plan, tmp / "data", tmp, notes, print_fn)
    if "parse" in plan.sections:
        result["parse"] = parse_speed(runs=plan.parse_runs, target_mb=plan.parse_mb)
        if result["parse"]["note"]:
            notes.append(result["parse"]["note"])
    if "prepare" in plan.sections:
        result["prepare"] = prepare_speed(runs=plan.repeats)
    if "retarget" in plan.sections:
        from kinetween.bench_retarget import retarget_section

        result["retarget"] = retarget_section(plan, checkpoint, notes, print_fn)
    if {"startup", "server"} & set(plan.sections):
        from kinetween.api import SHIPPED_MODEL
        from kinetween.bench_server import server_speed, startup_speed

        if checkpoint is None and not (SHIPPED_MODEL / "config.json").exists():
            notes.append(f"no shipped model at {SHIPPED_MODEL}: no start-up or server figures")
        else:
            if "server" in plan.sections:
                result["server"] = server_speed(requests=plan.server_requests, clients=plan.server_clients,
                                                checkpoint=checkpoint)
            if "startup" in plan.sections:
                result["startup"] = startup_speed(runs=plan.repeats)
    result["machine"].update(loadavg_end=list(os.getloadavg()), busy_end=cpu_busy())
    result["seconds"] = time.perf_counter() - t0
    return result


def write_json(result: dict, path) -> None:
    write_text_atomic(path, json.dumps(result, indent=1))
