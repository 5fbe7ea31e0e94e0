"""Ablation of the training recipe (README "Training recipe"): each change of the Quality work alone, on top of
the previous recipe, and all of them together, scored on the validation split by the LaFAN1 benchmark that
``train`` uses to choose ``best/`` (``evaluation.evaluate.validation_benchmark``: one sample per window, the
default sampler, L2P over interpolation's at 5 / 15 / 30 frames, velocity pop over real motion's).

    python benchmarks/quality_ablation.py [--steps 400] [--only NAME ...] [--table]

Every run trains from scratch with the same seed, model size and budget into ``runs/ablation/NAME`` (skipped when
its result exists; an interrupted run resumes), then writes ``docs/results/ablation/NAME.json`` atomically.
Short runs rank the changes; they are not the shipped model's figures.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from kinetween.data.dataset import load_dataset
from kinetween.evaluation.evaluate import validation_benchmark
from kinetween.fileio import write_text_atomic
from kinetween.training.checkpoint import load_model

# The previous recipe (what shipped before): every frame scored, the users' mixture, no scaling or envelope.
BEFORE = ["train.loss_frames=all", "train.lafan_fraction=0", "train.residual_scaling=false",
          "model.key_envelope=0", "train.losses.l_c=1",
          'train.keyframe_mixture={"random": 0.15, "transition": 0.55, "ends": 0.2, "sparse": 0.05, "single": 0.05}']
CHANGES = {  # name -> overrides on the previous recipe (BEFORE), or None = the current `small` preset ("all")
    "before": [],
    "task_loss_frames": ["train.loss_frames=task", "train.losses.l_c=0"],
    "lafan_half_the_batches": ["train.lafan_fraction=0.5"],
    "residual_scaling": ["train.residual_scaling=true"],
    "key_envelope": ["model.key_envelope=2"],
    "all": None,
}
ON_ALL = {  # name -> overrides on the current preset: the noise schedule, measured on top of everything else
    "all_cosine_schedule": ["diffusion.beta_schedule=cosine"],
}


def run(name: str, steps: int, data: str, out_root: Path, results: Path) -> dict:
    result_path = results / f"{name}.json"
    if result_path.exists():
        return json.loads(result_path.read_text())
    sets = ON_ALL[name] if name in ON_ALL else [] if CHANGES[name] is None else BEFORE + CHANGES[name]
    run_dir = out_root / name
    cmd = [sys.executable, "-m", "kinetween.cli", "train", "--data", data, "--out", str(run_dir), "--config",
           "small", "--steps", str(steps), "--set", "train.num_threads=1", "--set", f"train.eval_every={steps}",
           "--set", "train.eval_batches=2", "--set", "train.select_on=loss", "--set", "train.warmup_steps=100"]
    for s in sets:
        cmd += ["--set", s]
    if (run_dir / "last").exists():
        cmd.append("--resume")
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    model = load_model(run_dir / "last")
    bench = validation_benchmark(model, load_dataset(data), windows=128)
    out = {"name": name, "steps": steps, "overrides": sets, "validation": bench}
    write_text_atomic(result_path, json.dumps(out, indent=1))
    return out


def table(results: Path) -> str:
    rows = ["| change (alone, on the previous recipe; `all_*`: on the current one) | L2P / interp. 5 | 15 | 30 | "
            "pop / real |", "|---|---|---|---|---|"]
    for name in [*CHANGES, *ON_ALL]:
        p = results / f"{name}.json"
        if p.exists():
            v = json.loads(p.read_text())["validation"]
            rows.append(f"| {name} | {v['ratio_5']:.3f} | {v['ratio_15']:.3f} | {v['ratio_30']:.3f} | {v['pop']:.2f} |")
    return "\n".join(rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="datasets/bandai15")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--runs", default="runs/ablation")
    ap.add_argument("--out", default="docs/results/ablation")
    ap.add_argument("--only", nargs="*", choices=[*CHANGES, *ON_ALL])
    ap.add_argument("--table", action="store_true", help="only print the table of what --out holds")
    args = ap.parse_args()
    results = Path(args.out)
    results.mkdir(parents=True, exist_ok=True)
    if not args.table:
        for name in args.only or [*CHANGES, *ON_ALL]:
            r = run(name, args.steps, args.data, Path(args.runs), results)
            print(name, json.dumps(r["validation"]), flush=True)
    print(table(results))


if __name__ == "__main__":
    main()
