"""Quality against the number of sampling steps: L2P (LaFAN1 transitions of 5 / 15 / 30 frames) and FID (|c| = 10
and 20 random keys) of one checkpoint for each sampler and step count, on a prepared dataset's split, next to the
full 300-step DDPM sampler. Every setting uses the same seed, windows, key frames and FID splits, so the
differences between rows are the sampler's, not the draw's.

    python benchmarks/steps_sweep.py --data datasets/bandai15 --split test --out docs/results/steps_sweep

A setting is ``sampler:steps`` or ``sampler:steps:noise_scale`` (the sampling temperature,
``SampleConfig.noise_scale``; 1 when left out). Each setting is written to OUT/<sampler>_<steps>[_t<scale>].json as it
finishes; a rerun skips the settings already there, so
an interrupted sweep resumes. ``--table`` only prints the table (Markdown) of what OUT holds.
With one sample per window and 2 FID repeats the default sweep takes about 2 hours on 2 CPU cores; the 300-step
settings dominate (about 0.007 s per sample and step here).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from kinetween.api import load_model
from kinetween.evaluation.evaluate import DEFAULT_EVALUATOR, evaluate
from kinetween.evaluation.report import write_json
from kinetween.sampling.inbetween import SampleConfig

REFERENCE = ("ddpm", 300, 1.0)
# the reference first, then cheap to dear, so an interrupted sweep still answers "10 steps vs 300"
SETTINGS = [REFERENCE] + [(s, n, 1.0) for n in (5, 10, 20) for s in ("ddim", "dpmsolver", "ddpm", "paper")] + \
           [(s, n, 1.0) for n in (50,) for s in ("ddim", "dpmsolver", "ddpm", "paper")] + \
           [(s, n, 1.0) for s, n in (("ddim", 100), ("ddpm", 100), ("paper", 100), ("ddim", 300), ("paper", 300))]


def parse_setting(text: str) -> tuple[str, int, float]:
    sampler, steps, *scale = text.split(":")
    return sampler, int(steps), float(scale[0]) if scale else 1.0


def _file_name(sampler: str, steps: int, scale: float) -> str:
    return f"{sampler}_{steps}" + ("" if scale == 1.0 else f"_t{scale:g}") + ".json"


def _setting_of(stem: str) -> tuple[str, int, float]:
    sampler, steps, *scale = stem.split("_")
    return sampler, int(steps), float(scale[0][1:]) if scale else 1.0


def run(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model = load_model(args.checkpoint)
    settings = [parse_setting(s) for s in args.settings] if args.settings else SETTINGS
    for sampler, steps, scale in settings:
        path = out / _file_name(sampler, steps, scale)
        if path.exists():
            continue
        cfg = SampleConfig(sampler=sampler, num_inference_steps=steps, blend_frames=args.blend_frames,
                           noise_scale=scale)
        t = time.perf_counter()
        r = evaluate(model, args.data, evaluator_path=DEFAULT_EVALUATOR, samples=args.samples, repeats=args.repeats,
                     seed=args.seed, config=cfg, progress=args.progress, split=args.split,
                     bench_windows=args.windows, stitching=False)
        r["config"]["checkpoint"] = args.checkpoint or "shipped"
        write_json(r, path)  # atomic, without the example motions: a killed sweep leaves no half-written setting
        print(f"{sampler:9s} {steps:4d} steps, noise scale {scale:g}: {time.perf_counter() - t:7.1f} s  " + _row(r),
              flush=True)


def _figures(r) -> dict:
    b, d = r["inbetweening"]["model"], r["distribution"]["model"]
    return {"l2p5": b["5"]["l2p"], "l2p15": b["15"]["l2p"], "l2p30": b["30"]["l2p"],
            "fid10": d["10"]["fid"]["mean"], "fid20": d["20"]["fid"]["mean"], "div10": d["10"]["diversity"]["mean"],
            "mm10": (d["10"]["multimodality"] or {}).get("mean", float("nan"))}


def _row(r) -> str:
    f = _figures(r)
    return "L2P@5/15/30 {l2p5:.3f} {l2p15:.3f} {l2p30:.3f}  FID10/20 {fid10:.2f} {fid20:.2f}".format(**f)


def table(out: Path) -> str:
    found = {_setting_of(p.stem): json.loads(p.read_text()) for p in sorted(out.glob("*.json"))}
    if not found:
        return f"{out}: no results yet"
    ref = _figures(found[REFERENCE]) if REFERENCE in found else None
    any_r = next(iter(found.values()))
    interp = any_r["inbetweening"]["interpolation"]
    lines = ["| sampler | steps | noise scale | L2P@5 | L2P@15 | L2P@30 | FID \\|c\\|=10 | FID \\|c\\|=20 | Diversity \\|c\\|=10 | Multimodality \\|c\\|=10 |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for (s, n, scale), r in sorted(found.items(), key=lambda kv: (kv[0][0], -kv[0][1], -kv[0][2])):
        f = _figures(r)
        cells = []
        for k in ("l2p5", "l2p15", "l2p30", "fid10", "fid20", "div10", "mm10"):
            if f[k] != f[k]:  # NaN: Multimodality needs --samples >= 2
                cells.append("-")
                continue
            cell = f"{f[k]:.3f}" if k.startswith("l2p") else f"{f[k]:.2f}"
            if ref is not None and (s, n, scale) != REFERENCE and ref[k] == ref[k]:
                cell += f" ({f[k] / ref[k] - 1:+.1%})"
            cells.append(cell)
        lines.append(f"| {s} | {n} | {scale:g} | " + " | ".join(cells) + " |")
    dist = any_r["distribution"]
    real, di = dist["real"], dist["interpolation"]
    lines.append(f"| interpolation | - | - | {interp['5']['l2p']:.3f} | {interp['15']['l2p']:.3f} | "
                 f"{interp['30']['l2p']:.3f} | {di['10']['fid']['mean']:.2f} | {di['20']['fid']['mean']:.2f} | "
                 f"{di['10']['diversity']['mean']:.2f} | - |")
    lines.append(f"| real (two halves) | - | - | - | - | - | {real['fid']['mean']:.2f} | {real['fid']['mean']:.2f} | "
                 f"{real['diversity']['mean']:.2f} | - |")
    c = any_r["config"]
    lines.append(f"\n{c['split']} split, {c['benchmark_windows']} in-betweening windows, "
                 f"{c['distribution_windows']} full-length windows, {c['samples']} sample(s), {c['repeats']} FID repeats, "
                 f"blend {c['blend_frames']}, seed {c['seed']}; percentages relative to {REFERENCE[0]} "
                 f"{REFERENCE[1]} steps.")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the shipped model)")
    ap.add_argument("--data", default="datasets/bandai15")
    ap.add_argument("--split", default="test", choices=["test", "val"])
    ap.add_argument("--out", default="docs/results/steps_sweep")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--samples", type=int, default=1, help="samples per window (2 or more adds Multimodality)")
    ap.add_argument("--windows", type=int, default=None, help="thin the in-betweening windows to this many")
    ap.add_argument("--blend-frames", type=int, default=SampleConfig().blend_frames)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--settings", nargs="*", help="sampler:steps[:noise_scale] (default: the full sweep)")
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--table", action="store_true", help="only print the table of what --out holds")
    args = ap.parse_args()
    if not args.table:
        run(args)
    print(table(Path(args.out)))


if __name__ == "__main__":
    main()
