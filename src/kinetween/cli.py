"""The ``kinetween`` command. Each subcommand parses its arguments, calls one library function, writes its
result atomically and returns an exit code; there is no math here."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from pathlib import Path

from kinetween.errors import KinetweenError, quote
from kinetween.fileio import (MAX_FPS, MAX_OUTPUT_FRAMES, MAX_RENDER_FRAMES, MAX_SAMPLES, MIN_FPS, StagedFiles,
                              check_outputs)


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
    depth = [0] * sk.num_joints  # parents come before children: one pass
    for j, p in enumerate(sk.parents):
        depth[j] = depth[p] + 1 if p >= 0 else 0
    for j, name in enumerate(sk.names):
        d = depth[j]
        indent = "  " * d if d <= 32 else "  " * 32 + f"[depth {d}] "
        print(f"  {indent}{name}: {len(sk.channels[j])} channels {' '.join(sk.channels[j])}")
    return 0


def cmd_convert(args) -> int:
    from kinetween.api import check_motion_path, load_motion, resample, save_motion

    check_motion_path(args.output)
    check_outputs([args.output], [args.input, args.body_model])
    m = load_motion(args.input, body_model=args.body_model)
    if args.fps is not None:
        m = resample(m, args.fps, "--fps", source=args.input)
    save_motion(m, args.output)
    print(f"wrote {args.output}: {m.num_frames} frames at {m.fps:g} fps")
    return 0


def cmd_render(args) -> int:
    from kinetween.api import load_motion, resample
    from kinetween.render import check_render, render_motion

    check_render(args.out)
    check_outputs([args.out], [args.clip])
    m = load_motion(args.clip)
    if args.fps is not None:
        m = resample(m, args.fps, "--fps", source=args.clip)
    render_motion(m, args.out, highlight=args.highlight or [], num_panels=args.panels)
    print(f"wrote {args.out}")
    return 0


def cmd_prepare(args) -> int:
    from kinetween.data.prepare import prepare

    summary = prepare(args.data_dirs, args.out, fps=args.fps, window=args.window, stride=args.stride,
                      seed=args.seed, workers=args.workers, min_frames=args.min_frames)
    print(summary)
    return 0


def cmd_train(args) -> int:
    from kinetween.evaluation.evaluate import scored_position_std, validation_benchmark
    from kinetween.training.checkpoint import recover_run
    from kinetween.training.loop import resolve_config, train

    if int(os.environ.get("RANK", "0")) == 0:  # under torchrun rank 0 holds the run's lock; the others would fail on it
        recover_run(args.out)  # a save cut short by a kill is completed before the run folder is read
    cfg = resolve_config(args.config, args.set, resume_from=args.out if args.resume else None,
                         steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed, bf16=args.bf16)
    if args.init is not None and args.resume:
        from kinetween.errors import ConfigError
        raise ConfigError("--init: a resumed run continues from its own checkpoint; give --init or --resume, not both")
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
    from kinetween.errors import CheckpointError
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
    cfg = _sample_config(args)
    result = evaluate(model, args.data, evaluator_path=evaluator, samples=args.samples, quick=args.quick,
                      seed=args.seed, config=cfg, progress=True, split=args.split, repeats=args.repeats,
                      stitching=not args.no_stitching, stitch_pairs=args.stitch_pairs, stitch_clips=args.stitch_clips)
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
                                 clips=args.stitch_clips, config=_sample_config(args), progress=True)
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


def _sample_config(args):
    from kinetween.sampling.inbetween import SampleConfig

    return SampleConfig(sampler=args.sampler, num_inference_steps=args.num_inference_steps or None, eta=args.eta,
                        noise_scale=args.noise_scale, impute=getattr(args, "impute", False),
                        blend_frames=args.blend_frames,
                        bf16=getattr(args, "bf16", False))


def _load(args):
    from kinetween.api import load_model

    return load_model(args.checkpoint, device=args.device)


def _output_paths(out, n: int) -> list[Path]:
    """OUT (one sample) or OUT_0 ... OUT_{n-1} with OUT's extension."""
    out = Path(out)
    return [out] if n == 1 else [out.with_name(f"{out.stem}_{i}{out.suffix}") for i in range(n)]


def _preview_paths(path, args) -> list[Path]:
    return [Path(path).with_suffix(ext) for flag, ext in ((args.gif, ".gif"), (args.mp4, ".mp4")) if flag]


def _check_written(motion, path, args, source=None) -> int:
    """What writing ``motion`` to ``path`` (resampled to --fps, with previews) would make, checked before anything
    is generated or written: the frame count after resampling, a preview's length."""
    from kinetween.api import check_resample

    n = check_resample(motion, args.fps, "--fps", source) if args.fps is not None else motion.num_frames
    for p in _preview_paths(path, args):
        if n > MAX_RENDER_FRAMES:
            raise KinetweenError(f"{p}: a preview of {n} frames is longer than kinetween renders ({MAX_RENDER_FRAMES} "
                                 f"frames); drop --gif/--mp4 or use a lower --fps")
    return n


def _stage_outputs(staged: StagedFiles, motions, paths, args, highlight=()) -> None:
    """Write each motion (resampled to --fps) and its previews to ``staged``: nothing appears until every file of
    the command is written (see fileio.StagedFiles)."""
    from kinetween.api import resample, save_motion

    for m, p in zip(motions, paths):
        if args.fps is not None:
            m = resample(m, args.fps, "--fps")
        staged.write(p, lambda tmp, m=m: save_motion(m, tmp))
        for preview in _preview_paths(p, args):
            from kinetween.render import render_motion

            scale = (args.fps or m.fps) / m.fps
            staged.write(preview, lambda tmp, m=m: render_motion(
                m, tmp, highlight=[min(int(round(h * scale)), m.num_frames - 1) for h in highlight]))


def _write_outputs(motions, out, args, highlight=()):
    """Write OUT.bvh (or OUT_0.bvh ... OUT_{N-1}.bvh) and optional previews, all or nothing; returns the paths."""
    paths = _output_paths(out, len(motions))
    with StagedFiles() as staged:
        _stage_outputs(staged, motions, paths, args, highlight)
    return paths


def cmd_inbetween(args) -> int:
    from kinetween.api import check_motion_path, check_request, job_frames, read_jobs, run_inbetween_job

    if args.jobs:
        jobs = read_jobs(args.jobs)
        given = [k for k in ("clip", "poses", "keyframes", "at", "out", "joints", "path", "path_from") if getattr(args, k)]
        if given:
            raise KinetweenError(f"inbetween: --jobs takes the inputs from the job list; drop "
                                 f"--{given[0].replace('_', '-')}")
    else:
        if not args.out:
            raise KinetweenError("inbetween: --out is required")
        if not args.clip and not args.poses:
            raise KinetweenError("inbetween: give --clip with --keyframes, --poses with --at, or --jobs")
        if args.clip and args.poses:
            raise KinetweenError("inbetween: give --clip or --poses, not both")
        check_motion_path(args.out, "--out")
        if args.path and args.path_from:
            raise KinetweenError("inbetween: give --path or --path-from, not both")
        if args.path_no_facing and not args.path_from:
            raise KinetweenError("inbetween: --path-no-facing goes with --path-from (a --path file has a yaw column "
                                 "or not)")
        from kinetween.sampling.constraints import parse_joints_spec

        jobs = [{"clip": args.clip, "start_frame": args.start_frame, "keyframes": args.keyframes, "poses": args.poses,
                 "at": args.at, "out": args.out, "length": args.length, "seed": args.seed,
                 "joints": parse_joints_spec(args.joints, "--joints") if args.joints else None,
                 "path": args.path, "path_from": args.path_from}]
    plans = [(job, _output_paths(job["out"], args.samples)) for job in jobs]
    outputs = [q for _, paths in plans for p in paths for q in [p, *_preview_paths(p, args)]]
    inputs = [j.get(k) for j in jobs for k in ("clip", "poses", "path", "path_from") if j.get(k)]
    check_outputs(outputs, inputs + [args.jobs, args.checkpoint, args.map])
    model = _load(args)
    cfg = _sample_config(args)
    defaults = dict(length=args.length, seed=args.seed)
    constraint_kw = dict(fix_feet=args.fix_feet, path_facing=not args.path_no_facing, map=args.map,
                         reference_frame=args.reference_frame)

    def where(i, err):
        return KinetweenError(f"job {i + 1}: {err}" if args.jobs else str(err))

    # Every job is checked before any runs: the interpolation baseline goes through every check the model does
    # (inputs, key frames, skeleton, window limits) in milliseconds, and so does the size of what is written.
    for i, (job, paths) in enumerate(plans):
        try:
            check_request(job_frames(job), job.get("length") or args.length, args.samples)
            dry, _ = run_inbetween_job(model, job, defaults=defaults, num_samples=1, config=cfg,
                                       method="interpolation", device="cpu", **constraint_kw)
            _check_written(dry[0], paths[0], args)
        except KinetweenError as err:
            raise where(i, err) from None
    with StagedFiles() as staged:
        for i, (job, paths) in enumerate(plans):
            try:
                motions, at = run_inbetween_job(model, job, defaults=defaults, num_samples=args.samples, config=cfg,
                                                method=args.method, device=args.device, **constraint_kw)
                _stage_outputs(staged, motions, paths, args, highlight=at)
            except KinetweenError as err:
                raise where(i, err) from None
    for _, paths in plans:
        print("wrote " + ", ".join(map(str, paths)))
    return 0


def cmd_stitch(args) -> int:
    from kinetween.api import load_motion, resample, save_motion, stitch

    _check_stitch_io(args)
    model = _load(args)
    clips = [load_motion(c) for c in args.clips]
    m = stitch(model, clips, transition=args.transition, context=args.context, keep_placement=args.keep_placement,
               seed=args.seed, config=_sample_config(args), method=args.method, device=args.device, map=args.map,
               reference_frame=args.reference_frame)
    if args.fps:
        m = resample(m, args.fps, "--fps")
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


def _check_stitch_io(args) -> None:
    """Before any work: the output is a motion file kinetween writes, and neither it nor a preview is a clip."""
    from kinetween.api import check_motion_path

    check_motion_path(args.out, "--out")
    check_outputs([args.out, *_preview_paths(args.out, args)], [*args.clips, args.checkpoint])


def cmd_map(args) -> int:
    from kinetween.api import load_motion
    from kinetween.data.retarget import describe_mapping, save_mapping
    from kinetween.sampling.on_rig import resolve_mapping

    if args.out:
        check_outputs([args.out], [args.clip, args.map])
    clip = load_motion(args.clip)
    mapping = resolve_mapping(args.map, clip.skeleton)
    print(describe_mapping(mapping, clip.skeleton))
    if args.out:
        save_mapping(mapping, args.out)
        print(f"wrote {args.out}")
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

    plan = QUICK if args.quick else BenchPlan()
    if args.only:
        import dataclasses

        plan = dataclasses.replace(plan, sections=tuple(s.strip() for s in args.only.split(",") if s.strip()))
    result = run_bench(plan, checkpoint=args.checkpoint, print_fn=progress)
    print(format_report(result))
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    return 0


def cmd_blender_addon(args) -> int:
    import zipfile

    from kinetween.fileio import atomic_path

    if not str(args.out).lower().endswith(".zip"):
        raise KinetweenError(f"--out: {args.out}: the add-on is a .zip (Blender installs it from one)")
    source = Path(__file__).resolve().parent / "assets" / "blender" / "kinetween_addon"
    files = sorted(source.glob("*.py"))
    with atomic_path(args.out, ".zip") as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for f in files:
            z.write(f, f"kinetween_addon/{f.name}")
    print(f"wrote {args.out}: the kinetween add-on ({len(files)} files); install it in Blender with Edit > "
          "Preferences > Add-ons > Install (4.2+: Install from Disk)")
    return 0


def cmd_serve(args) -> int:
    from kinetween.server import serve

    return serve(args.host, args.port, checkpoint=args.checkpoint, device=args.device, open_browser=args.open,
                 upload_bytes=int(args.max_upload_mb * (1 << 20)), print_fn=lambda line: print(line, flush=True))


# --- argument types: every value is checked when the command line is read (argparse reports "argument --x: ...")

def _int_in(lo: int, hi: int | None = None):
    def parse(text):
        try:
            v = int(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected an integer, got {quote(text)}") from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be {f'from {lo} to {hi}' if hi is not None else f'>= {lo}'}, "
                                             f"got {v}")
        return v
    parse.__name__ = "integer"
    return parse


def _float_in(lo: float, hi: float, *, low_open: bool = False, what: str = "a number"):
    def parse(text):
        try:
            v = float(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected {what}, got {quote(text)}") from None
        if not (math.isfinite(v) and (v > lo if low_open else v >= lo) and v <= hi):
            rng = f"{'above' if low_open else 'from'} {lo:g}{' and up' if low_open else ''} to {hi:g}"
            raise argparse.ArgumentTypeError(f"must be {what} {rng}, got {quote(text)}")
        return v
    parse.__name__ = "number"
    return parse


_fps = _float_in(MIN_FPS, MAX_FPS, what="a frame rate")
_SEED = _int_in(0, 2**63 - 1)


def _frames(what: str):
    def parse(text):
        from kinetween.api import parse_frames
        from kinetween.errors import KeyframeError

        try:
            return parse_frames(text, what)
        except KeyframeError as err:
            raise argparse.ArgumentTypeError(str(err).removeprefix(f"{what}: ")) from None
    parse.__name__ = "frame list"
    return parse


def _device(text):
    """cpu, or cuda / cuda:N / mps when this machine has them (else the error says what it has)."""
    text = str(text).strip()
    if text == "cpu":
        return text
    import torch

    cuda = torch.cuda.device_count() if torch.cuda.is_available() else 0
    mps = getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available()
    kind, colon, index = text.partition(":")
    ok = (kind == "cuda" and cuda > 0 and (not colon or (index.isdigit() and int(index) < cuda))) or \
         (text == "mps" and mps)
    if not ok:
        have = ["cpu"] + ([f"cuda (cuda:0..cuda:{cuda - 1})"] if cuda else []) + (["mps"] if mps else [])
        raise argparse.ArgumentTypeError(f"{quote(text)} is not available on this machine; available: {', '.join(have)}")
    return text


class _Parser(argparse.ArgumentParser):
    """Argument errors are one line (no usage block), naming the argument. A value the argument types reject is a
    KinetweenError like any other bad input (exit status 1); a malformed command line is argparse's (status 2).
    ``deferred``: functions that add arguments to this parser when it is first used (see ``_add_sampler_args``)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.deferred = []

    def _complete(self):
        while self.deferred:
            self.deferred.pop(0)(self)

    def parse_known_args(self, args=None, namespace=None):
        self._complete()
        return super().parse_known_args(args, namespace)

    def format_help(self):
        self._complete()
        return super().format_help()

    def format_usage(self):
        self._complete()
        return super().format_usage()

    def _get_value(self, action, arg_string):
        try:
            return super()._get_value(action, arg_string)
        except argparse.ArgumentError as err:
            if isinstance(err.__context__, argparse.ArgumentTypeError):
                raise KinetweenError(str(err)) from None
            raise

    def error(self, message):
        message = " ".join(str(message).split())
        if len(message) > 300:
            message = message[:297] + "..."
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _add_sampler_args(p):
    """The sampling settings shared by inbetween, stitch and evaluate; defaults are the library's. Reading them
    imports torch, so they are added when the subcommand is parsed or its help shown (``_Parser.deferred``), and
    ``kinetween --help``, ``info``, ``convert`` and ``render`` start without torch."""
    p.deferred.append(_sampler_args)


def _sampler_args(p):
    from kinetween.diffusion.samplers import SAMPLERS
    from kinetween.sampling.inbetween import SampleConfig

    default = SampleConfig()  # the CLI's sampling defaults are the library's
    p.add_argument("--sampler", default=default.sampler, choices=list(SAMPLERS))
    p.add_argument("--num-inference-steps", type=_int_in(0, 10_000), default=default.num_inference_steps,
                   help="sampling steps (0 = all of the model's diffusion steps)")
    p.add_argument("--eta", type=_float_in(0.0, 1.0), default=default.eta, help="DDIM stochasticity (ddim only)")
    p.add_argument("--noise-scale", type=_float_in(0.0, 2.0), default=default.noise_scale,
                   help="scale of the starting noise, a temperature: below 1 is less varied and closer to the "
                   "likeliest motion (0 = the same motion for every seed)")
    p.add_argument("--blend-frames", type=_int_in(0, MAX_OUTPUT_FRAMES), default=default.blend_frames,
                   help="frames over which the final key-pose correction is spread")
    p.add_argument("--seed", type=_SEED, default=0)


def _add_sampling_options(p):
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the model shipped with kinetween)")
    p.add_argument("--method", default="model", choices=["model", "interpolation", "zero-velocity"])
    _add_sampler_args(p)
    p.add_argument("--impute", action="store_true", help="also impose the noised key poses at every step")
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast")
    p.add_argument("--fps", type=_fps, default=None, help="write the output resampled to this rate")
    p.add_argument("--gif", action="store_true", help="also write a GIF preview (key poses in red)")
    p.add_argument("--mp4", action="store_true", help="also write an MP4 preview")
    p.add_argument("--device", type=_device, default="cpu", help="cpu, cuda, cuda:N or mps (where available)")


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    parser = _Parser(prog="kinetween", formatter_class=fmt,
                                     description="Motion in-betweening and stitching with a diffusion model.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="in-between a gap and stitch two clips shipped with kinetween",
                       formatter_class=fmt)
    p.add_argument("--out", default="kinetween-demo", help="folder for the BVH files and GIFs")
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the shipped model)")
    p.add_argument("--seed", type=_SEED, default=0)
    p.add_argument("--no-render", action="store_true", help="skip the GIF previews")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("bench", help="speed of sampling, training, BVH parsing and prepare on this machine",
                       formatter_class=fmt)
    p.add_argument("--quick", action="store_true", help="fewer models, step counts and runs (about a minute)")
    p.add_argument("--json", default=None, metavar="OUT", help="also write the figures to this JSON file")
    p.add_argument("--checkpoint", default=None, help="time this checkpoint instead of the shipped model")
    p.add_argument("--only", default=None, metavar="SECTIONS", help="comma-separated sections to measure, of "
                   "sampling, training, parse, prepare, startup, server (default: all)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("serve", help="local HTTP server with the model loaded once: JSON API and a browser editor",
                       formatter_class=fmt)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (another than localhost makes the "
                   "server reachable from other machines; it has no authentication)")
    p.add_argument("--port", type=_int_in(0, 65535), default=8765, help="port (0: any free one)")
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the model shipped with kinetween)")
    p.add_argument("--open", action="store_true", help="open the editor in the default browser")
    p.add_argument("--max-upload-mb", type=_float_in(0.0, 1024.0, low_open=True), default=16.0,
                   help="largest request body (an uploaded BVH) in MiB")
    p.add_argument("--device", type=_device, default="cpu", help="cpu, cuda, cuda:N or mps (where available)")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("blender-addon", help="write the Blender add-on (a .zip to install in Blender's preferences)",
                       formatter_class=fmt)
    p.add_argument("--out", default="kinetween_blender.zip", help="the .zip to write")
    p.set_defaults(func=cmd_blender_addon)

    p = sub.add_parser("info", help="joints, frames, fps, duration and channel layout of a BVH file", formatter_class=fmt)
    p.add_argument("clip")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("convert", help="BVH or AMASS .npz in, BVH or glTF (.glb) out, optionally resampled",
                       formatter_class=fmt)
    p.add_argument("input")
    p.add_argument("output", help="OUT.bvh, OUT.glb or OUT.gltf")
    p.add_argument("--fps", type=_fps, default=None, help="resample to this frame rate")
    p.add_argument("--body-model", default=None,
                   help="AMASS input: the subject's SMPL-H/SMPL-X model .npz for its bone lengths (default: neutral)")
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("render", help="stick-figure preview as GIF, MP4 or a PNG strip", formatter_class=fmt)
    p.add_argument("clip")
    p.add_argument("--out", required=True, help="OUT.gif, OUT.mp4 or OUT.png")
    p.add_argument("--highlight", type=_frames("--highlight"), default=None, help="frames drawn in red, e.g. 0-9,40")
    p.add_argument("--fps", type=_fps, default=None, help="resample before rendering")
    p.add_argument("--panels", type=_int_in(1, 64), default=8, help="frames side by side in a PNG strip")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("prepare", help="turn folders of BVH clips into a training dataset", formatter_class=fmt)
    p.add_argument("data_dirs", nargs="+")
    p.add_argument("--out", required=True)
    p.add_argument("--fps", type=_fps, default=15.0)
    p.add_argument("--window", type=_int_in(2, MAX_OUTPUT_FRAMES), default=75)
    p.add_argument("--stride", type=_int_in(1, MAX_OUTPUT_FRAMES), default=None,
                   help="training-window stride (default: window // 8)")
    p.add_argument("--min-frames", type=_int_in(1, MAX_OUTPUT_FRAMES), default=None,
                   help="clips shorter than this (at the target fps) are dropped (default: window // 5)")
    p.add_argument("--seed", type=_SEED, default=0, help="seed of the split by clip")
    p.add_argument("--workers", type=_int_in(1, 256), default=None,
                   help="parallel parser processes (default: CPU count)")
    p.set_defaults(func=cmd_prepare)

    p = sub.add_parser("train", help="train the diffusion model on a prepared dataset", formatter_class=fmt)
    p.add_argument("--data", required=True, help="a folder written by `kinetween prepare`")
    p.add_argument("--out", required=True, help="run folder (checkpoints last/ and best/, log.csv, loss.png)")
    p.add_argument("--config", default="small", help="preset: tiny, small or paper")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value, e.g. model.d_model=128 (repeatable)")
    p.add_argument("--steps", type=_int_in(1, 10**9), default=None, help="training steps (default: the preset's)")
    p.add_argument("--batch-size", type=_int_in(1, 65536), default=None)
    p.add_argument("--lr", type=_float_in(0.0, 10.0, low_open=True), default=None)
    p.add_argument("--seed", type=_SEED, default=None)
    p.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=None, help="bfloat16 autocast")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--init", metavar="CHECKPOINT", default=None,
                   help="fine-tune: start from this checkpoint's weights (e.g. RUN/best or the shipped model's folder) "
                        "with a new optimizer and learning-rate schedule; its model settings must match --config")
    p.add_argument("--device", type=_device, default="cpu", help="cpu, cuda, cuda:N or mps (where available)")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="benchmark the baselines and a model on test windows (LaFAN1 protocol, "
                       "FID/Diversity/Multimodality, physical measures)", formatter_class=fmt)
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the model shipped with kinetween)")
    p.add_argument("--data", required=True, help="a prepared dataset (its test split) or a folder of BVH test clips")
    p.add_argument("--evaluator", default=None, help="evaluator folder (default: the one shipped with kinetween)")
    p.add_argument("--json", default=None, metavar="OUT.json", help="write the figures as JSON")
    p.add_argument("--report", default=None, metavar="OUT.md", help="write a Markdown report with PNG plots beside it")
    p.add_argument("--quick", action="store_true", help="fewer windows, samples and repeats (about a minute)")
    p.add_argument("--samples", type=_int_in(1, 1000), default=None, help="samples per condition (default: 10, quick: 3)")
    _add_sampler_args(p)
    p.add_argument("--method-only", default=None, choices=["baselines"], help="score only the baselines (no model)")
    p.add_argument("--device", type=_device, default="cpu")
    p.add_argument("--repeats", type=_int_in(1, 10_000), default=None, help="repeats of the distribution metrics for the ± "
                   "(default: 20, quick: 3)")
    p.add_argument("--split", default="test", choices=["test", "val"],
                   help="split of a prepared dataset to score (choose settings on val, report test)")
    p.add_argument("--stitching", action="store_true", help="run only the stitching benchmark (clip frame rate)")
    p.add_argument("--no-stitching", action="store_true", help="leave the stitching benchmark out")
    p.add_argument("--stitch-pairs", type=_int_in(1, 100_000), default=None,
                   help="clip pairs of the stitching benchmark (default: 50, quick: 4)")
    p.add_argument("--stitch-clips", default=None, metavar="DIR",
                   help="BVH clips for the stitching benchmark when a prepared dataset's source clips are not "
                   "reachable from here (default: the dataset's own, from its meta.json)")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("train-evaluator", help="train the motion embedding (autoencoder + real-vs-corrupted classifier) used for FID/Diversity/Multimodality",
                       formatter_class=fmt)
    p.add_argument("--data", required=True, help="a folder written by `kinetween prepare`")
    p.add_argument("--out", required=True, help="evaluator folder to write")
    p.add_argument("--steps", type=_int_in(1, 10**9), default=2000, help="training steps of the evaluator")
    p.add_argument("--seed", type=_SEED, default=0)
    p.set_defaults(func=cmd_train_evaluator)

    p = sub.add_parser("inbetween", help="generate motion through key poses", formatter_class=fmt)
    p.add_argument("--clip", help="take the key poses from this BVH (resampled to the model's fps)")
    p.add_argument("--keyframes", type=_frames("--keyframes"),
                   help="output frames whose poses are the key poses, e.g. 0-9,40")
    p.add_argument("--start-frame", type=_int_in(0), default=0, help="source frame of --clip that is output frame 0")
    p.add_argument("--poses", help="a BVH whose every frame is a key pose")
    p.add_argument("--at", type=_frames("--at"), help="output frame of each --poses frame, e.g. 0,30,55")
    p.add_argument("--jobs", help="a JSON list of {clip, start_frame, keyframes, out} or {poses, at, out} jobs")
    p.add_argument("--out", help="OUT.bvh (with --samples N: OUT_0.bvh ...)")
    p.add_argument("--length", type=_int_in(1, MAX_OUTPUT_FRAMES), default=None,
                   help="output frames (default: up to the last key frame; longer extrapolates past it)")
    p.add_argument("--samples", type=_int_in(1, MAX_SAMPLES), default=1)
    p.add_argument("--joints", action="append", metavar="FRAMES:GROUPS",
                   help="key only these joints at these key frames, e.g. 40:legs,root (repeat, or separate with ';'); "
                   "groups: all, root, root-position, legs, left-leg, right-leg, feet, arms, left-arm, right-arm, "
                   "hands, head, spine, upper-body, lower-body, or joint names; other key frames stay whole poses")
    p.add_argument("--path", metavar="PATH.csv", help="root path to follow: lines of frame, x, z[, yaw] (output "
                   "frames; x, z in the clip's units and world frame; yaw in degrees about +Y, 0 = facing +Z)")
    p.add_argument("--path-from", metavar="CLIP", help="follow the root path (and facing) of this clip, resampled to the "
                   "model's fps, from output frame 0")
    p.add_argument("--path-no-facing", action="store_true", help="with --path-from, take the ground path only")
    p.add_argument("--fix-feet", action="store_true", help="lock planted feet (two-bone IK on the legs; key poses kept)")
    _add_rig_options(p)
    _add_sampling_options(p)
    p.set_defaults(func=cmd_inbetween)

    p = sub.add_parser("stitch", help="join clips with generated transitions", formatter_class=fmt)
    p.add_argument("clips", nargs="+")
    p.add_argument("--transition", type=_int_in(1, MAX_OUTPUT_FRAMES), required=True,
                   help="new frames between clips, at the clips' rate")
    p.add_argument("--context", type=_int_in(1, 1000), default=10, help="key frames taken from each side (model frames)")
    p.add_argument("--keep-placement", action="store_true", help="do not move the next clip to continue the last")
    p.add_argument("--out", required=True)
    _add_rig_options(p)
    _add_sampling_options(p)
    for action in p._actions:  # stitching also has the clip-rate crossfade baseline (sampling/stitch.py)
        if action.dest == "method":
            action.choices = [*action.choices, "crossfade"]
    p.set_defaults(func=cmd_stitch)

    p = sub.add_parser("map", help="how a clip's rig maps onto the model's body (the starting point of a --map file)",
                       formatter_class=fmt)
    p.add_argument("clip")
    p.add_argument("--map", default=None, help="check this mapping file against the clip instead of detecting one")
    p.add_argument("--out", default=None, help="write the mapping as JSON (edit it, then pass it as --map)")
    p.set_defaults(func=cmd_map)
    return parser


def _add_rig_options(p):
    p.add_argument("--map", default=None, metavar="MAP.json",
                   help="joint mapping of the clip's rig onto the model's body (default: detected; see "
                   "`kinetween map`)")
    p.add_argument("--reference-frame", type=_int_in(0, 10**9), default=None, metavar="N",
                   help="a frame of the clip as the rig's reference pose (default: its rest pose)")


# The library names its parameters; on the command line they are flags.
_FLAGS = {"keyframes": "--keyframes", "at": "--at", "length": "--length", "start_frame": "--start-frame",
          "num_samples": "--samples", "num_inference_steps": "--num-inference-steps", "eta": "--eta",
          "noise_scale": "--noise-scale",
          "sampler": "--sampler", "blend_frames": "--blend-frames", "transition": "--transition",
          "context": "--context", "method": "--method", "config": "--config", "override": "--set",
          "out_dir": "--out", "resume": "--resume", "batch_size": "--batch-size", "joints": "--joints",
          "path": "--path", "path_from": "--path-from", "reference_frame": "--reference-frame", "map": "--map"}
_PARAM = re.compile(r"(^|: )(" + "|".join(_FLAGS) + r")(?=[: ])")


def _as_flags(message: str) -> str:
    """'keyframes: frame 80 ...' -> '--keyframes: frame 80 ...'; not in a job's message ('job 2: ...'), where the
    names are the job file's keys."""
    if re.match(r"(.*: )?job [0-9]+: ", message):
        return message
    return _PARAM.sub(lambda m: m.group(1) + _FLAGS[m.group(2)], message, count=1)


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return args.func(args)
    except KinetweenError as err:
        print(f"kinetween: error: {_one_line(_as_flags(str(err)))}", file=sys.stderr)
        return 1
    except OSError as err:  # an I/O failure no library function turned into a KinetweenError
        from kinetween.errors import write_reason

        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        print(f"kinetween: error: {_one_line(where + write_reason(err))}", file=sys.stderr)
        return 1
    except MemoryError:
        print("kinetween: error: out of memory", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("kinetween: interrupted", file=sys.stderr)
        return 130


def _one_line(message: str, limit: int = 1000) -> str:
    message = " ".join(message.split())
    return message if len(message) <= limit else message[:limit - 3] + "..."


if __name__ == "__main__":
    raise SystemExit(main())
