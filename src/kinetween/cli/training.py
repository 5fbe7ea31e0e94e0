"""Commands that make and score models: ``prepare``, ``train``, ``evaluate``, ``train-evaluator``."""

from __future__ import annotations

import argparse
import os

from kinetween.cli.args import FORMAT, add_device, add_sampler_args, device, float_in, fps, int_in, sample_config, seed
from kinetween.config import MAX_OUTPUT_FRAMES
from kinetween.errors import CheckpointError, ConfigError


def add_parsers(sub) -> None:
    p = sub.add_parser("prepare", help="turn folders of BVH clips into a training dataset", formatter_class=FORMAT)
    p.add_argument("data_dirs", nargs="+")
    p.add_argument("--out", required=True)
    p.add_argument("--fps", type=fps, default=15.0)
    p.add_argument("--window", type=int_in(2, MAX_OUTPUT_FRAMES), default=75)
    p.add_argument("--stride", type=int_in(1, MAX_OUTPUT_FRAMES), default=None,
                   help="training-window stride (default: window // 8)")
    p.add_argument("--min-frames", type=int_in(1, MAX_OUTPUT_FRAMES), default=None,
                   help="clips shorter than this (at the target fps) are dropped (default: window // 5)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the split by clip")
    p.add_argument("--workers", type=int_in(1, 256), default=None,
                   help="parallel parser processes (default: CPU count)")
    p.set_defaults(func=cmd_prepare)

    p = sub.add_parser("train", help="train the diffusion model on a prepared dataset", formatter_class=FORMAT)
    p.add_argument("--data", required=True, help="a folder written by `kinetween prepare`")
    p.add_argument("--out", required=True, help="run folder (checkpoints last/ and best/, log.csv, loss.png)")
    p.add_argument("--config", default="small", help="preset: tiny, small or paper")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value, e.g. model.d_model=128 (repeatable)")
    p.add_argument("--steps", type=int_in(1, 10**9), default=None, help="training steps (default: the preset's)")
    p.add_argument("--batch-size", type=int_in(1, 65536), default=None)
    p.add_argument("--lr", type=float_in(0.0, 10.0, low_open=True), default=None)
    p.add_argument("--seed", type=seed, default=None)
    p.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=None,
                   help="bfloat16 autocast on or off (default: the config's train.bf16; 'auto' in the presets but "
                        "tiny: measured at the start of the run, bf16 only where it trains clearly faster)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--init", metavar="CHECKPOINT", default=None,
                   help="fine-tune: start from this checkpoint's weights (e.g. RUN/best or the shipped model's folder) "
                        "with a new optimizer and learning-rate schedule and the checkpoint's model settings "
                        "(--config gives the training settings)")
    add_device(p)
    p.set_defaults(func=cmd_train)
    _add_evaluate(sub)

    p = sub.add_parser("train-evaluator", help="train the motion embedding (autoencoder + real-vs-corrupted "
                       "classifier) used for FID/Diversity/Multimodality", formatter_class=FORMAT)
    p.add_argument("--data", required=True, help="a folder written by `kinetween prepare`")
    p.add_argument("--out", required=True, help="evaluator folder to write")
    p.add_argument("--steps", type=int_in(1, 10**9), default=2000, help="training steps of the evaluator")
    p.add_argument("--seed", type=seed, default=0)
    p.set_defaults(func=cmd_train_evaluator)


def _add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="benchmark the baselines and a model on test windows (LaFAN1 protocol, "
                       "FID/Diversity/Multimodality, physical measures)", formatter_class=FORMAT)
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the model shipped with kinetween)")
    p.add_argument("--data", required=True, help="a prepared dataset (its test split) or a folder of BVH test clips")
    p.add_argument("--evaluator", default=None, help="evaluator folder (default: the one shipped with kinetween)")
    p.add_argument("--json", default=None, metavar="OUT.json", help="write the figures as JSON")
    p.add_argument("--report", default=None, metavar="OUT.md", help="write a Markdown report with PNG plots beside it")
    p.add_argument("--quick", action="store_true", help="fewer windows, samples and repeats (about a minute)")
    p.add_argument("--samples", type=int_in(1, 1000), default=None, help="samples per condition (default: 10, quick: 3)")
    p.add_argument("--method-only", default=None, choices=["baselines"], help="score only the baselines (no model)")
    p.add_argument("--device", type=device, default="cpu")
    p.add_argument("--repeats", type=int_in(1, 10_000), default=None, help="repeats of the distribution metrics for "
                   "the ± (default: 20, quick: 3)")
    p.add_argument("--split", default="test", choices=["test", "val"],
                   help="split of a prepared dataset to score (choose settings on val, report test)")
    p.add_argument("--stitching", action="store_true", help="run only the stitching benchmark (clip frame rate)")
    p.add_argument("--no-stitching", action="store_true", help="leave the stitching benchmark out")
    p.add_argument("--stitch-pairs", type=int_in(1, 100_000), default=None,
                   help="clip pairs of the stitching benchmark (default: 50, quick: 4)")
    p.add_argument("--stitch-clips", default=None, metavar="DIR",
                   help="BVH clips for the stitching benchmark when a prepared dataset's source clips are not "
                   "reachable from here (default: the dataset's own, from its meta.json)")
    add_sampler_args(p)  # last, as `--help` has always listed them
    p.set_defaults(func=cmd_evaluate)


def cmd_prepare(args) -> int:
    from kinetween.data.prepare import prepare

    summary = prepare(args.data_dirs, args.out, fps=args.fps, window=args.window, stride=args.stride,
                      seed=args.seed, workers=args.workers, min_frames=args.min_frames)
    print(summary)
    return 0


def cmd_train(args) -> int:
    from kinetween.evaluation.evaluate import scored_position_std, validation_benchmark
    from kinetween.training.checkpoint import recover_run
    from kinetween.training.loop import train
    from kinetween.training.setup import resolve_config

    if int(os.environ.get("RANK", "0")) == 0:  # under torchrun rank 0 holds the run's lock; the others would fail on it
        recover_run(args.out)  # a save cut short by a kill is completed before the run folder is read
    if args.init is not None and args.resume:
        raise ConfigError("--init: a resumed run continues from its own checkpoint; give --init or --resume, not both")
    cfg = resolve_config(args.config, args.set, resume_from=args.out if args.resume else None, init_from=args.init,
                         steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed, bf16=args.bf16)
    result = train(cfg, args.data, args.out, resume=args.resume, device=args.device,
                   val_benchmark=validation_benchmark, init_from=args.init, position_std=scored_position_std)
    if int(os.environ.get("RANK", "0")) != 0:  # under torchrun only rank 0 tracks best/ and reports
        return 130 if result.interrupted else 0
    state = "interrupted; resume with --resume" if result.interrupted else "done"
    what = "benchmark score" if cfg.train.select_on == "benchmark" else "loss"
    print(f"{state}: step {result.step}, best validation {what} {result.best_val:.4f}, checkpoints in {result.out_dir}")
    return 130 if result.interrupted else 0


def cmd_evaluate(args) -> int:
    from pathlib import Path

    from kinetween.api import SHIPPED_MODEL, load_model
    from kinetween.evaluation.evaluate import DEFAULT_EVALUATOR, evaluate
    from kinetween.evaluation.report import format_summary, write_json, write_report

    model = None
    if args.method_only != "baselines":
        if args.checkpoint is None and not (SHIPPED_MODEL / "config.json").exists():
            raise CheckpointError(f"evaluate: no --checkpoint given and no shipped model at {SHIPPED_MODEL}; pass "
                                  "--checkpoint RUN/best, or --method-only baselines")
        model = load_model(args.checkpoint, device=args.device)
    if args.stitching:  # only the stitching benchmark (evaluation/stitching.py)
        return _stitching_only(args, model)
    evaluator = Path(args.evaluator) if args.evaluator else DEFAULT_EVALUATOR
    if not (evaluator / "config.json").is_file():
        raise CheckpointError(f"evaluate: no evaluator at {evaluator}; pass --evaluator PATH (train one with "
                              "`kinetween train-evaluator --data DATASET --out PATH`)")
    result = evaluate(model, args.data, evaluator_path=evaluator, samples=args.samples, quick=args.quick,
                      seed=args.seed, config=sample_config(args), progress=True, split=args.split,
                      repeats=args.repeats, stitching=not args.no_stitching, stitch_pairs=args.stitch_pairs,
                      stitch_clips=args.stitch_clips)
    print(format_summary(result))
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    if args.report:
        print("wrote " + ", ".join(map(str, write_report(result, args.report))))
    return 0


def _stitching_only(args, model) -> int:
    from kinetween.evaluation.report import write_json, write_stitching_report
    from kinetween.evaluation.stitching import PAIRS, format_table, stitching_benchmark

    result = stitching_benchmark(model, args.data, args.split, pairs=args.stitch_pairs or PAIRS, seed=args.seed,
                                 clips=args.stitch_clips, config=sample_config(args), progress=True)
    print("\n".join(format_table(result)))
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    if args.report:
        print(f"wrote {write_stitching_report(result, args.report)}")
    return 0


def cmd_train_evaluator(args) -> int:
    from kinetween.evaluation.evaluator import train_evaluator

    info = train_evaluator(args.data, args.out, steps=args.steps, seed=args.seed, progress=True)
    v = info["validation"]
    acc = ", ".join(f"{k} {a:.0%}" for k, a in (v.get("accuracy") or {}).items())
    print(f"wrote {args.out}: {info['parameters']} parameters, {info['steps']} steps in {info['seconds']:.0f} s; "
          f"{v['split']} reconstruction RMSE {v['rmse_normalised']:.3f} (normalised input), "
          f"{v['rmse_cm']:.2f} cm (joint positions), {v['rmse_body_cm']:.2f} cm (relative to the root); "
          f"real-vs-corruption accuracy: {acc}")
    return 0
