"""The ``kinetween`` command. Each subcommand parses its arguments, calls one library function, writes its
result atomically and returns an exit code; there is no math here."""

from __future__ import annotations

import argparse
import json
import re
import sys

from kinetween.diffusion.keyframes import parse_frame_spec
from kinetween.diffusion.samplers import SAMPLERS
from kinetween.errors import KinetweenError
from kinetween.sampling.inbetween import SampleConfig

_DEFAULT = SampleConfig()  # the CLI's sampling defaults are the library's
SAMPLER_NAMES = list(SAMPLERS)


# --- subcommands -----------------------------------------------------------------------------------------

def cmd_info(args) -> int:
    from kinetween.data.bvh import load_bvh

    m = load_bvh(args.clip)
    sk = m.skeleton
    info = {"file": str(args.clip), "joints": sk.num_joints, "frames": m.num_frames, "fps": m.fps,
            "duration_s": round(m.duration, 4), "trajectory_joint": sk.names[m.trajectory_joint()],
            "end_sites": len(sk.end_sites),
            "channels": {n: list(c) for n, c in zip(sk.names, sk.channels)},
            "hierarchy": {n: (sk.names[p] if p >= 0 else None) for n, p in zip(sk.names, sk.parents)}}
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{args.clip}: {m.num_frames} frames at {m.fps:g} fps ({m.duration:.2f} s), {sk.num_joints} joints, "
          f"{len(sk.end_sites)} End Sites, trajectory joint {info['trajectory_joint']}")
    for j, name in enumerate(sk.names):
        depth, p = 0, sk.parents[j]
        while p >= 0:
            depth, p = depth + 1, sk.parents[p]
        print(f"  {'  ' * depth}{name}: {len(sk.channels[j])} channels {' '.join(sk.channels[j])}")
    return 0


def cmd_convert(args) -> int:
    from kinetween.api import load_motion, save_motion

    m = load_motion(args.input, body_model=args.body_model)
    if args.fps:
        m = m.resample(args.fps)
    save_motion(m, args.output)
    print(f"wrote {args.output}: {m.num_frames} frames at {m.fps:g} fps")
    return 0


def cmd_render(args) -> int:
    from kinetween.data.bvh import load_bvh
    from kinetween.render import render_motion

    m = load_bvh(args.clip)
    if args.fps:
        m = m.resample(args.fps)
    highlight = parse_frame_spec(args.highlight) if args.highlight else []
    render_motion(m, args.out, highlight=highlight, num_panels=args.panels)
    print(f"wrote {args.out}")
    return 0


def cmd_prepare(args) -> int:
    from kinetween.data.prepare import prepare

    summary = prepare(args.data_dirs, args.out, fps=args.fps, window=args.window, stride=args.stride,
                      seed=args.seed, workers=args.workers, min_frames=args.min_frames)
    print(summary)
    return 0


def cmd_train(args) -> int:
    from kinetween.evaluation.evaluate import validation_benchmark
    from kinetween.training.loop import resolve_config, train

    cfg = resolve_config(args.config, args.set, resume_from=args.out if args.resume else None,
                         steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed, bf16=args.bf16)
    result = train(cfg, args.data, args.out, resume=args.resume, device=args.device,
                   val_benchmark=validation_benchmark)
    state = "interrupted; resume with --resume" if result.interrupted else "done"
    print(f"{state}: step {result.step}, best validation loss {result.best_val:.4f}, checkpoints in {result.out_dir}")
    return 130 if result.interrupted else 0


def cmd_evaluate(args) -> int:
    from pathlib import Path

    from kinetween.api import SHIPPED_MODEL, load_model
    from kinetween.errors import CheckpointError
    from kinetween.evaluation.evaluate import DEFAULT_EVALUATOR, evaluate
    from kinetween.evaluation.report import format_summary, write_json, write_report

    model = None
    if args.method_only != "baselines":
        if args.checkpoint is None and not (SHIPPED_MODEL / "config.json").exists():
            raise CheckpointError(f"evaluate: no --checkpoint given and no shipped model at {SHIPPED_MODEL}; pass "
                                  "--checkpoint RUN/best, or --method-only baselines")
        model = load_model(args.checkpoint, device=args.device)
    evaluator = Path(args.evaluator) if args.evaluator else DEFAULT_EVALUATOR
    if not (evaluator / "config.json").is_file():
        raise CheckpointError(f"evaluate: no evaluator at {evaluator}; pass --evaluator PATH (train one with "
                              "`kinetween train-evaluator --data DATASET --out PATH`)")
    cfg = _sample_config(args)
    result = evaluate(model, args.data, evaluator_path=evaluator, samples=args.samples, quick=args.quick,
                      seed=args.seed, config=cfg, progress=True, split=args.split, repeats=args.repeats)
    print(format_summary(result))
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    if args.report:
        print("wrote " + ", ".join(map(str, write_report(result, args.report))))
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


def _sample_config(args):
    return SampleConfig(sampler=args.sampler, num_inference_steps=args.num_inference_steps or None, eta=args.eta,
                        impute=getattr(args, "impute", False), blend_frames=args.blend_frames,
                        bf16=getattr(args, "bf16", False))


def _load(args):
    from kinetween.api import load_model

    return load_model(args.checkpoint, device=args.device)


def _write_outputs(motions, out, args, highlight=()):
    """Write OUT.bvh (or OUT_0.bvh ... OUT_{N-1}.bvh) and optional previews; returns the paths."""
    from pathlib import Path

    from kinetween.api import save_motion

    out = Path(out)
    paths = [out] if len(motions) == 1 else [out.with_name(f"{out.stem}_{i}{out.suffix}") for i in range(len(motions))]
    for m, p in zip(motions, paths):
        if args.fps:
            m = m.resample(args.fps)
        save_motion(m, p)
        for flag, ext in ((args.gif, ".gif"), (args.mp4, ".mp4")):
            if flag:
                from kinetween.render import render_motion

                scale = (args.fps or m.fps) / m.fps
                render_motion(m, p.with_suffix(ext), highlight=[int(round(h * scale)) for h in highlight])
    return paths


def cmd_inbetween(args) -> int:
    from kinetween.api import read_jobs, run_inbetween_job

    jobs = read_jobs(args.jobs) if args.jobs else [
        {"clip": args.clip, "start_frame": args.start_frame, "keyframes": args.keyframes, "poses": args.poses,
         "at": args.at, "out": args.out, "length": args.length, "seed": args.seed}]
    if not args.jobs and not args.out:
        raise KinetweenError("inbetween: --out is required")
    model = _load(args)
    for i, job in enumerate(jobs):
        try:
            motions, at = run_inbetween_job(model, job, defaults=dict(length=args.length, seed=args.seed),
                                            num_samples=args.samples, config=_sample_config(args),
                                            method=args.method, device=args.device)
            paths = _write_outputs(motions, job["out"], args, highlight=at)
        except KinetweenError as err:
            raise KinetweenError(f"job {i + 1}: {err}" if args.jobs else str(err)) from None
        print("wrote " + ", ".join(map(str, paths)))
    return 0


def cmd_stitch(args) -> int:
    from kinetween.api import load_motion, save_motion, stitch

    model = _load(args)
    clips = [load_motion(c) for c in args.clips]
    m = stitch(model, clips, transition=args.transition, context=args.context, keep_placement=args.keep_placement,
               seed=args.seed, config=_sample_config(args), method=args.method, device=args.device)
    if args.fps:
        m = m.resample(args.fps)
    save_motion(m, args.out)
    if args.gif or args.mp4:
        from kinetween.render import render_motion

        a = clips[0].num_frames
        for flag, ext in ((args.gif, ".gif"), (args.mp4, ".mp4")):
            if flag:
                from pathlib import Path

                render_motion(m, Path(args.out).with_suffix(ext), highlight=range(a, a + args.transition))
    print(f"wrote {args.out}: {m.num_frames} frames at {m.fps:g} fps")
    return 0


def cmd_demo(args) -> int:
    from pathlib import Path

    from kinetween.demo import format_summary, run_demo

    result = run_demo(args.out, checkpoint=args.checkpoint, seed=args.seed, render=not args.no_render)
    print(format_summary(result))
    written = [f for r in result["clips"] for f in r["files"].values()] + list(result["files"].values())
    print(f"wrote {len(written)} files to {args.out}: " + ", ".join(Path(f).name for f in written))
    print(f"done in {result['seconds']:.1f} s")
    return 0


def cmd_bench(args) -> int:
    from kinetween.bench import QUICK, BenchPlan, format_report, run_bench, write_json

    def progress(line):
        print(line, file=sys.stderr, flush=True)

    result = run_bench(QUICK if args.quick else BenchPlan(), checkpoint=args.checkpoint, print_fn=progress)
    print(format_report(result))
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    return 0


def _add_sampler_args(p):
    """The sampling settings shared by inbetween, stitch and evaluate; defaults are the library's."""
    p.add_argument("--sampler", default=_DEFAULT.sampler, choices=SAMPLER_NAMES)
    p.add_argument("--num-inference-steps", type=int, default=_DEFAULT.num_inference_steps,
                   help="sampling steps (0 = all of the model's diffusion steps)")
    p.add_argument("--eta", type=float, default=_DEFAULT.eta, help="DDIM stochasticity (ddim only)")
    p.add_argument("--blend-frames", type=int, default=_DEFAULT.blend_frames,
                   help="frames over which the final key-pose correction is spread")
    p.add_argument("--seed", type=int, default=0)


def _add_sampling_options(p):
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the model shipped with kinetween)")
    p.add_argument("--method", default="model", choices=["model", "interpolation", "zero-velocity"])
    _add_sampler_args(p)
    p.add_argument("--impute", action="store_true", help="also impose the noised key poses at every step")
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast")
    p.add_argument("--fps", type=float, default=None, help="write the output resampled to this rate")
    p.add_argument("--gif", action="store_true", help="also write a GIF preview (key poses in red)")
    p.add_argument("--mp4", action="store_true", help="also write an MP4 preview")
    p.add_argument("--device", default="cpu")


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(prog="kinetween", formatter_class=fmt,
                                     description="Motion in-betweening and stitching with a diffusion model.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="in-between a gap and stitch two clips shipped with kinetween",
                       formatter_class=fmt)
    p.add_argument("--out", default="kinetween-demo", help="folder for the BVH files and GIFs")
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the shipped model)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-render", action="store_true", help="skip the GIF previews")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("bench", help="speed of sampling, training, BVH parsing and prepare on this machine",
                       formatter_class=fmt)
    p.add_argument("--quick", action="store_true", help="fewer models, step counts and runs (about a minute)")
    p.add_argument("--json", default=None, metavar="OUT", help="also write the figures to this JSON file")
    p.add_argument("--checkpoint", default=None, help="time this checkpoint instead of the shipped model")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("info", help="joints, frames, fps, duration and channel layout of a BVH file", formatter_class=fmt)
    p.add_argument("clip")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("convert", help="BVH or AMASS .npz in, BVH or glTF (.glb) out, optionally resampled",
                       formatter_class=fmt)
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--fps", type=float, default=None, help="resample to this frame rate")
    p.add_argument("--body-model", default=None,
                   help="AMASS input: the subject's SMPL-H/SMPL-X model .npz for its bone lengths (default: neutral)")
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("render", help="stick-figure preview as GIF, MP4 or a PNG strip", formatter_class=fmt)
    p.add_argument("clip")
    p.add_argument("--out", required=True, help="OUT.gif, OUT.mp4 or OUT.png")
    p.add_argument("--highlight", default=None, help="frames drawn in red, e.g. 0-9,40")
    p.add_argument("--fps", type=float, default=None, help="resample before rendering")
    p.add_argument("--panels", type=int, default=8, help="frames side by side in a PNG strip")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("prepare", help="turn folders of BVH clips into a training dataset", formatter_class=fmt)
    p.add_argument("data_dirs", nargs="+")
    p.add_argument("--out", required=True)
    p.add_argument("--fps", type=float, default=15.0)
    p.add_argument("--window", type=int, default=75)
    p.add_argument("--stride", type=int, default=None, help="training-window stride (default: window // 8)")
    p.add_argument("--min-frames", type=int, default=None,
                   help="clips shorter than this (at the target fps) are dropped (default: window // 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the split by clip")
    p.add_argument("--workers", type=int, default=None, help="parallel parser processes (default: CPU count)")
    p.set_defaults(func=cmd_prepare)

    p = sub.add_parser("train", help="train the diffusion model on a prepared dataset", formatter_class=fmt)
    p.add_argument("--data", required=True, help="a folder written by `kinetween prepare`")
    p.add_argument("--out", required=True, help="run folder (checkpoints last/ and best/, log.csv, loss.png)")
    p.add_argument("--config", default="small", help="preset: tiny, small or paper")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value, e.g. model.d_model=128 (repeatable)")
    p.add_argument("--steps", type=int, default=None, help="training steps (default: the preset's)")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=None, help="bfloat16 autocast")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda", "mps"])
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="benchmark the baselines and a model on test windows (LaFAN1 protocol, "
                       "FID/Diversity/Multimodality, physical measures)", formatter_class=fmt)
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the model shipped with kinetween)")
    p.add_argument("--data", required=True, help="a prepared dataset (its test split) or a folder of BVH test clips")
    p.add_argument("--evaluator", default=None, help="evaluator folder (default: the one shipped with kinetween)")
    p.add_argument("--json", default=None, metavar="OUT.json", help="write the figures as JSON")
    p.add_argument("--report", default=None, metavar="OUT.md", help="write a Markdown report with PNG plots beside it")
    p.add_argument("--quick", action="store_true", help="fewer windows, samples and repeats (about a minute)")
    p.add_argument("--samples", type=int, default=None, help="samples per condition (default: 10, quick: 3)")
    _add_sampler_args(p)
    p.add_argument("--method-only", default=None, choices=["baselines"], help="score only the baselines (no model)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--repeats", type=int, default=None, help="repeats of the distribution metrics for the ± "
                   "(default: 20, quick: 3)")
    p.add_argument("--split", default="test", choices=["test", "val"],
                   help="split of a prepared dataset to score (choose settings on val, report test)")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("train-evaluator", help="train the motion autoencoder used for FID/Diversity/Multimodality",
                       formatter_class=fmt)
    p.add_argument("--data", required=True, help="a folder written by `kinetween prepare`")
    p.add_argument("--out", required=True, help="evaluator folder to write")
    p.add_argument("--steps", type=int, default=2000, help="training steps of the evaluator")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_train_evaluator)

    p = sub.add_parser("inbetween", help="generate motion through key poses", formatter_class=fmt)
    p.add_argument("--clip", help="take the key poses from this BVH (resampled to the model's fps)")
    p.add_argument("--keyframes", help="output frames whose poses are the key poses, e.g. 0-9,40")
    p.add_argument("--start-frame", type=int, default=0, help="source frame of --clip that is output frame 0")
    p.add_argument("--poses", help="a BVH whose every frame is a key pose")
    p.add_argument("--at", help="output frame of each --poses frame, e.g. 0,30,55")
    p.add_argument("--jobs", help="a JSON list of {clip, start_frame, keyframes, out} or {poses, at, out} jobs")
    p.add_argument("--out", help="OUT.bvh (with --samples N: OUT_0.bvh ...)")
    p.add_argument("--length", type=int, default=None,
                   help="output frames (default: up to the last key frame; longer extrapolates past it)")
    p.add_argument("--samples", type=int, default=1)
    _add_sampling_options(p)
    p.set_defaults(func=cmd_inbetween)

    p = sub.add_parser("stitch", help="join clips with generated transitions", formatter_class=fmt)
    p.add_argument("clips", nargs="+")
    p.add_argument("--transition", type=int, required=True, help="new frames between clips, at the clips' rate")
    p.add_argument("--context", type=int, default=10, help="key frames taken from each side (model frames)")
    p.add_argument("--keep-placement", action="store_true", help="do not move the next clip to continue the last")
    p.add_argument("--out", required=True)
    _add_sampling_options(p)
    p.set_defaults(func=cmd_stitch)
    return parser


# The library names its parameters; on the command line they are flags.
_FLAGS = {"keyframes": "--keyframes", "at": "--at", "length": "--length", "start_frame": "--start-frame",
          "num_samples": "--samples", "num_inference_steps": "--num-inference-steps", "eta": "--eta",
          "sampler": "--sampler", "blend_frames": "--blend-frames", "transition": "--transition",
          "context": "--context", "method": "--method", "config": "--config", "override": "--set",
          "out_dir": "--out", "resume": "--resume", "batch_size": "--batch-size"}
_PARAM = re.compile(r"(^|: )(" + "|".join(_FLAGS) + r")(?=[: ])")


def _as_flags(message: str) -> str:
    """'keyframes: frame 80 ...' -> '--keyframes: frame 80 ...' (also after a 'job 2: ' prefix)."""
    return _PARAM.sub(lambda m: m.group(1) + _FLAGS[m.group(2)], message, count=1)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KinetweenError as err:
        print(f"kinetween: error: {_as_flags(str(err))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("kinetween: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
