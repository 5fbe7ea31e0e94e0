"""``kinetween bench``: how fast sampling, training, BVH parsing, ``prepare``, start-up and ``kinetween serve`` run
on this machine.

``run_bench(plan)`` returns a JSON-ready dict (medians of several runs, with the machine they came from);
``format_report`` turns it into the table the CLI prints. Speed does not depend on the weights, so models
without a checkpoint get random ones. Other processes on the machine slow every figure: the report records the
load average at the start and end, and figures taken under load are not comparable with idle ones.

The training figures come from ``kinetween.bench_training`` (its DDP worker runs under ``torch.distributed.run``),
the start-up and server figures from ``kinetween.bench_server``, the retargeting overhead (an in-between on
another rig against the same request on the body) from ``kinetween.bench_retarget``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import statistics
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import torch

from kinetween.assets import CLIPS, SAMPLE_CLIP
from kinetween.bench_models import random_model
from kinetween.errors import ConfigError
from kinetween.fileio import write_text_atomic

PARSE_SAMPLE = SAMPLE_CLIP
SECTIONS = ("sampling", "training", "parse", "prepare", "startup", "server", "retarget")
WINDOW = 75
KEYS = list(range(10)) + list(range(WINDOW - 10, WINDOW))  # 10 context frames each side, as in LaFAN1 tests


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


# --------------------------------------------------------------------------------------- helpers

def machine_info() -> dict:
    """CPU model and the vector extensions that decide bf16 speed (AVX2-only CPUs emulate bf16 matmuls)."""
    try:
        info = dict(ln.split(":", 1) for ln in Path("/proc/cpuinfo").read_text().split("\n\n")[0].splitlines()
                    if ":" in ln)
        info = {k.strip(): v.strip() for k, v in info.items()}
    except OSError:
        info = {}
    isa = [f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if f in info.get("flags", "").split()]
    return {"cpu": info.get("model name") or platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "isa": isa, "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "python": platform.python_version(), "loadavg_start": list(os.getloadavg()), "busy_start": cpu_busy()}


def cpu_busy(interval: float = 1.0) -> float | None:
    """Fraction of all CPUs busy during ``interval`` while this process sleeps, i.e. used by other processes
    (the load average lags by minutes); None where /proc/stat is missing."""
    def sample():
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        return sum(fields), fields[3] + fields[4]  # total, idle + iowait

    try:
        (t0, i0), _ = sample(), time.sleep(interval)
        t1, i1 = sample()
    except (OSError, ValueError, IndexError):
        return None
    return 1.0 - (i1 - i0) / max(t1 - t0, 1)


def timed(fn, runs: int) -> dict[str, float]:
    """Median and best wall-clock seconds, and median CPU seconds of this process (less sensitive to other
    processes competing for the cores; on an idle machine the two agree)."""
    wall, cpu = [], []
    for _ in range(runs):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {"median": statistics.median(wall), "best": min(wall), "cpu": statistics.median(cpu), "runs": runs}


def build_large_file(sample: Path, out: Path, target_mb: float) -> Path:
    """Write ``sample``'s hierarchy followed by its frames repeated until the file is about target_mb."""
    text = Path(sample).read_text()
    head, _, rest = text.partition("\nMOTION")
    lines = rest.splitlines()
    frame_time = next(ln for ln in lines if ln.strip().lower().startswith("frame time"))
    frames = [ln for ln in lines[lines.index(frame_time) + 1:] if ln.strip()]
    per_frame = sum(len(f) + 1 for f in frames) / len(frames)
    count = max(1, int(target_mb * 1e6 / per_frame))
    body = [frames[i % len(frames)] for i in range(count)]
    Path(out).write_text(f"{head}\nMOTION\nFrames: {count}\n{frame_time.strip()}\n" + "\n".join(body) + "\n")
    return Path(out)


# --------------------------------------------------------------------------------------- parse and prepare

def parse_speed(path=None, runs: int = 7, target_mb: float = 5.0, bvhio: bool = True) -> dict:
    """MB/s of kinetween's ``load_bvh`` (bytes to a Motion, quaternions included) and of bvhio's ``readAsBvh``
    (its parse, without its hierarchy conversion) on the same file; without ``path`` a file of about
    ``target_mb`` is built by repeating the frames of a shipped clip."""
    from kinetween.data.bvh import load_bvh

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(path) if path else build_large_file(PARSE_SAMPLE, Path(tmp) / "large.bvh", target_mb)
        mb = path.stat().st_size / 1e6
        motion = load_bvh(path)  # warm-up (imports, page cache), and a check that it parses
        ours = timed(lambda: load_bvh(path), runs)
        out = {"file": path.name, "file_mb": mb, "frames": motion.num_frames, "joints": motion.skeleton.num_joints,
               "kinetween_mb_s": mb / ours["median"], "kinetween_best_mb_s": mb / ours["best"],
               "kinetween_cpu_mb_s": mb / ours["cpu"], "runs": runs, "bvhio_mb_s": None, "note": ""}
        if not bvhio:
            return out
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                import bvhio as bvhio_mod
        except ImportError:
            out["note"] = "bvhio not installed (pip install 'kinetween[test]'): no comparison"
            return out
        n = max(3, runs // 2)
        theirs = timed(lambda: bvhio_mod.readAsBvh(str(path)), n)
        out.update(bvhio_mb_s=mb / theirs["median"], bvhio_best_mb_s=mb / theirs["best"],
                   bvhio_cpu_mb_s=mb / theirs["cpu"], bvhio_runs=n, ratio=theirs["median"] / ours["median"])
    return out


def prepare_speed(sources=CLIPS, runs: int = 3) -> dict:
    """Seconds ``prepare`` (one worker) takes per minute of motion kept, median of ``runs``."""
    from kinetween.data.prepare import prepare

    times, summary = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            t0 = time.perf_counter()
            summary = prepare([sources], Path(tmp) / f"p{i}", workers=1, progress=False)
            times.append(time.perf_counter() - t0)
    minutes = sum(summary.minutes.values())
    sec = statistics.median(times)
    return {"files": summary.files, "minutes": minutes, "seconds": sec, "seconds_per_minute": sec / minutes,
            "runs": runs}


# --------------------------------------------------------------------------------------- sampling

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

    clip = load_bvh(PARSE_SAMPLE)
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


# --------------------------------------------------------------------------------------- all of it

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


def _pct(x) -> str:
    return "?" if x is None else f"{x:.0%}"


def _fmt(x: float) -> str:
    return f"{x:.3g}" if x < 1000 else f"{x:.0f}"


def format_report(result: dict) -> str:
    m = result["machine"]
    lines = [f"kinetween bench on {m['cpu']} ({m['cpus']} CPUs, {' '.join(m['isa']) or 'no AVX2'}), torch "
             f"{m['torch']} with {m['torch_threads']} threads, Python {m['python']}; CPUs busy with other work "
             f"{_pct(m['busy_start'])} at the start, {_pct(m.get('busy_end'))} at the end (load average "
             f"{m['loadavg_start'][0]:.2f}, {m.get('loadavg_end', [0])[0]:.2f})"]
    rows = result.get("sampling")
    if rows:
        steps = sorted({r["steps"] for r in rows}, reverse=True)
        lines += ["", "Sampling: seconds per 75-frame in-between (median of up to "
                  f"{result['plan']['repeats']} runs; ~ = extrapolated from fewer steps), and GFLOP/s achieved",
                  f"{'model':34s}{'params':>8} {'dtype':6}{'batch':>6}  {'sampler':10}"
                  + "".join(f"{str(s) + ' st':>10}" for s in steps) + f"{'GFLOP/s':>9}"]
        groups = {}
        for r in rows:
            groups.setdefault((r["label"], r["dtype"], r["batch"], r["sampler"]), {})[r["steps"]] = r
        for (label, dtype, batch, sampler), cells in groups.items():
            measured = [c for c in cells.values() if not c["estimated"]]
            best = _fmt(max(measured, key=lambda c: c["steps"])["gflops"]) if measured else "-"
            text = "".join(f"{('~' if cells[s]['estimated'] else '') + _fmt(cells[s]['seconds']):>10}"
                           if s in cells else f"{'-':>10}" for s in steps)
            params = next(iter(cells.values()))["params"] / 1e6
            lines.append(f"{label:34s}{params:7.1f}M {dtype:6}{batch:>6}  {sampler:10}{text}{best:>9}")
    if result.get("training"):
        lines += ["", "Training: batch_losses + backward + AdamW (median of the timed steps after a warm-up; * = the "
                  "warm-up step alone, too slow to repeat; GFLOP = 3 x forward)",
                  f"{'config':8}{'params':>8}  {'dtype':6}{'procs':>6}{'threads':>8}{'batch':>6}{'steps/s':>9}"
                  f"{'windows/s':>11}{'GFLOP/step':>12}{'GFLOP/s':>9}"]
        for r in result["training"]:
            lines.append(f"{r['config']:8}{r['params'] / 1e6:7.2f}M  {r['dtype']:6}{r['procs']:>6}{r['threads']:>8}"
                         f"{r['batch']:>6}{('*' if r['warmup_only'] else '') + _fmt(r['steps_per_s']):>9}"
                         f"{_fmt(r['windows_per_s']):>11}"
                         f"{_fmt(r['gflop_per_step']):>12}{_fmt(r['gflops']):>9}")
    p = result.get("parse")
    if p:
        theirs = (f", bvhio readAsBvh {p['bvhio_mb_s']:.1f} MB/s ({p['ratio']:.1f}x slower)" if p["bvhio_mb_s"]
                  else ", bvhio: not installed")
        lines += ["", f"BVH parse of {p['file_mb']:.2f} MB ({p['frames']} frames, {p['joints']} joints), median of "
                  f"{p['runs']}: kinetween load_bvh {p['kinetween_mb_s']:.1f} MB/s{theirs}"]
    q = result.get("prepare")
    if q:
        lines.append(f"prepare (1 worker) on the {q['files']} shipped clips, {q['minutes']:.2f} min of motion: "
                     f"{q['seconds']:.2f} s, i.e. {q['seconds_per_minute']:.2f} s per minute of motion")
    from kinetween.bench_retarget import format_lines as retarget_lines
    from kinetween.bench_server import format_lines

    lines += format_lines(result)
    lines += retarget_lines(result)
    lines += [""] + [f"note: {n}" for n in result["notes"]] + [f"bench took {result['seconds']:.0f} s"]
    return "\n".join(lines)


def write_json(result: dict, path) -> None:
    write_text_atomic(path, json.dumps(result, indent=1))
