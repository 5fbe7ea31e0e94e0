"""Ablation of the training recipe (README "Training recipe"): each change of the Quality work alone, on top of
the previous recipe, and all of them together, scored on the validation split by the LaFAN1 benchmark that
``train`` uses to choose ``best/`` (``evaluation.evaluate.validation_benchmark``: one sample per window, the
default sampler, L2P over interpolation's at 5 / 15 / 30 frames, velocity pop over real motion's).

    python benchmarks/quality_ablation.py [--steps 400] [--only NAME ...] [--init CK] [--table]

Every run trains from scratch with the same seed, model size and budget into ``runs/ablation/NAME`` (skipped when
its result exists; an interrupted run resumes), then writes ``docs/results/ablation/NAME.json`` atomically.
Short runs rank the changes; they are not the shipped model's figures. The ``ft_*`` rows instead fine-tune a
trained checkpoint for 300 steps on 2 processes: ``ft_*`` ``--init`` (default ``runs/task1/best``, where the
shipped run started), ``ft2_*`` the stage-2 run's ``runs/task2/best``, ``ft4_*`` the stage-3 run's ``runs/task4/best`` and ``ft5_*`` the
stage-4 (shipped) run's ``runs/task5/best``, each with its recipe.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from kinetween.data.dataset import load_dataset
from kinetween.evaluation.evaluate import validation_benchmark
from kinetween.fileio import write_text_atomic
from kinetween.sampling.inbetween import SampleConfig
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
# name -> overrides of a short fine-tuning of a trained checkpoint (--init; FINE_TUNE_STEPS steps on 2 processes):
# the changes made after the recipe above, each alone and together, against the same fine-tuning without them.
FINE_TUNE = {
    "ft_control": ["train.losses.l_p_acc=0"],
    "ft_acc2": ["train.losses.l_p_acc=2"],
    "ft_acc10": ["train.losses.l_p_acc=10"],
    "ft_hermite": ["train.losses.l_p_acc=0", "model.baseline=hermite"],
    "ft_hermite_acc10": ["train.losses.l_p_acc=10", "model.baseline=hermite"],
    # From the shipped model (FINE_TUNE_FROM), with its recipe: replaying windows at other speeds, against none.
    "ft2_control": [],
    "ft2_time_warp_1.5": ["train.time_warp=1.5"],
    "ft2_time_warp_2": ["train.time_warp=2"],
    # From the stage-3 model (the shipped one): mirroring half the windows left to right, against none.
    "ft4_control": [],
    "ft4_mirror": ["train.mirror_prob=0.5"],
    "ft4_control_1000": [],
    "ft4_mirror_1000": ["train.mirror_prob=0.5"],
    "ft4_scored_0.3": ["train.losses.l_p_scored=0.3"],
    "ft4_scored_1": ["train.losses.l_p_scored=1"],
    "ft4_scored_3": ["train.losses.l_p_scored=3"],
    "ft5_control": ["train.mirror_prob=0.5", "train.losses.l_p_scored=1"],
    "ft5_acc20": ["train.mirror_prob=0.5", "train.losses.l_p_scored=1", "train.losses.l_p_acc=20"],
    # Rare contents drawn more often (train.balance_contents), scored at the default noise scale 0.4 (compare with
    # ft5_control's checkpoint scored the same way: benchmarks/score_checkpoints.py runs/ablation/ft5_control/last).
    "ft5_balance_0.5": ["train.mirror_prob=0.5", "train.losses.l_p_scored=1", "train.balance_contents=0.5"],
    "ft5_balance_1": ["train.mirror_prob=0.5", "train.losses.l_p_scored=1", "train.balance_contents=1"],
    # A key envelope flat at the key (model.key_envelope_shape=gauss: no first-order velocity jump from the correction).
    "ft5_gauss_envelope": ["train.mirror_prob=0.5", "train.losses.l_p_scored=1", "model.key_envelope_shape=gauss"],
    # Arms of another window of the batch (train.arm_mix_prob): gestures over legs and root paths never captured
    # together, for motion styles outside the training data.
    "ft5_arm_mix_0.25": ["train.mirror_prob=0.5", "train.losses.l_p_scored=1", "train.arm_mix_prob=0.25"],
    "ft5_arm_mix_0.5": ["train.mirror_prob=0.5", "train.losses.l_p_scored=1", "train.arm_mix_prob=0.5"],
}
FINE_TUNE_FROM = {name: "runs/task2/best" for name in FINE_TUNE if name.startswith("ft2_")}  # else --init
FINE_TUNE_FROM.update({name: "runs/task4/best" for name in FINE_TUNE if name.startswith("ft4_")})
FINE_TUNE_FROM.update({name: "runs/task5/best" for name in FINE_TUNE if name.startswith("ft5_")})
FINE_TUNE_STEPS = 300
STEPS_OF = {"ft4_control_1000": 1000, "ft4_mirror_1000": 1000}  # rows longer than FINE_TUNE_STEPS
FINE_TUNE_SETTINGS = ["train.warmup_steps=30", "train.lr=2e-4", "train.eval_every=150", "train.eval_batches=4",
                      "train.num_threads=1"]


def fine_tune(name: str, init: str, data: str, out_root: Path, results: Path) -> dict:
    result_path = results / f"{name}.json"
    if result_path.exists():
        return json.loads(result_path.read_text())
    run_dir = out_root / name
    init = FINE_TUNE_FROM.get(name, init)
    sets = FINE_TUNE_SETTINGS + FINE_TUNE[name]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "kinetween.cli",
           "train", "--data", data, "--out", str(run_dir), "--config", "small", "--steps", str(STEPS_OF.get(name, FINE_TUNE_STEPS))]
    cmd += ["--resume"] if (run_dir / "last").exists() else ["--init", init]
    for s in sets:
        cmd += ["--set", s]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "OMP_NUM_THREADS": "1"})
    bench = validation_benchmark(load_model(run_dir / "last"), load_dataset(data), windows=128)
    out = {"name": name, "steps": STEPS_OF.get(name, FINE_TUNE_STEPS), "init": init, "overrides": sets,
           "noise_scale": SampleConfig().noise_scale, "validation": bench}
    write_text_atomic(result_path, json.dumps(out, indent=1))
    return out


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
    out = {"name": name, "steps": steps, "overrides": sets, "noise_scale": SampleConfig().noise_scale,
           "validation": bench}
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
    ft = [json.loads((results / f"{n}.json").read_text()) for n in FINE_TUNE if (results / f"{n}.json").exists()]
    # rows scored before the sampling temperature existed were sampled at noise scale 1
    key = lambda r: (r["init"], r["steps"], r.get("noise_scale", 1.0))  # noqa: E731
    for init, steps, scale in dict.fromkeys(key(r) for r in ft):
        rows += ["", f"| fine-tuning {init} for {steps} steps, scored at noise scale {scale:g} | L2P / interp. 5 | 15 "
                 "| 30 | pop / real (context) | pop / real (10 random keys) |", "|---|---|---|---|---|---|"]
        for r in (r for r in ft if key(r) == (init, steps, scale)):
            v = r["validation"]
            sets = " ".join(FINE_TUNE[r["name"]])
            rows.append(f"| {r['name']} ({f'`{sets}`' if sets else 'the recipe as it is'}) | {v['ratio_5']:.3f} | {v['ratio_15']:.3f}"
                        f" | {v['ratio_30']:.3f} | {v['pop']:.2f} | {v['pop_keys']:.2f} |")
    return "\n".join(rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="datasets/bandai15")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--runs", default="runs/ablation")
    ap.add_argument("--out", default="docs/results/ablation")
    ap.add_argument("--only", nargs="*", choices=[*CHANGES, *ON_ALL, *FINE_TUNE])
    ap.add_argument("--init", default="runs/task1/best", help="the checkpoint the ft_* rows fine-tune")
    ap.add_argument("--table", action="store_true", help="only print the table of what --out holds")
    args = ap.parse_args()
    results = Path(args.out)
    results.mkdir(parents=True, exist_ok=True)
    if not args.table:
        for name in args.only or [*CHANGES, *ON_ALL, *FINE_TUNE]:
            r = (fine_tune(name, args.init, args.data, Path(args.runs), results) if name in FINE_TUNE
                 else run(name, args.steps, args.data, Path(args.runs), results))
            print(name, json.dumps(r["validation"]), flush=True)
    print(table(results))


if __name__ == "__main__":
    main()
