"""The ``kinetween`` command. Each subcommand parses its arguments, calls one library function, writes its
result atomically and returns an exit code; there is no math here."""

from __future__ import annotations

import argparse
import json
import sys

from kinetween.diffusion.keyframes import parse_frame_spec
from kinetween.errors import KinetweenError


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
    from kinetween.data.bvh import load_bvh, save_bvh

    m = load_bvh(args.input)
    if args.fps:
        m = m.resample(args.fps)
    save_bvh(m, args.output)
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
    from kinetween.data.dataset import prepare

    summary = prepare(args.data_dirs, args.out, fps=args.fps, window=args.window, stride=args.stride,
                      seed=args.seed, workers=args.workers, min_frames=args.min_frames)
    print(summary)
    return 0


def cmd_train(args) -> int:
    from kinetween.config import apply_overrides, get_preset
    from kinetween.training.loop import train

    cfg = apply_overrides(get_preset(args.config), args.set)
    tr = cfg.train
    changes = {k: v for k, v in (("steps", args.steps), ("batch_size", args.batch_size), ("lr", args.lr),
                                 ("seed", args.seed)) if v is not None}
    if args.bf16 is not None:
        changes["bf16"] = args.bf16
    if changes:
        import dataclasses

        cfg = dataclasses.replace(cfg, train=dataclasses.replace(tr, **changes))
    result = train(cfg, args.data, args.out, resume=args.resume, device=args.device)
    state = "interrupted; resume with --resume" if result.interrupted else "done"
    print(f"{state}: step {result.step}, best validation loss {result.best_val:.4f}, checkpoints in {result.out_dir}")
    return 130 if result.interrupted else 0


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(prog="kinetween", formatter_class=fmt,
                                     description="Motion in-betweening and stitching with a diffusion model.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("info", help="joints, frames, fps, duration and channel layout of a BVH file", formatter_class=fmt)
    p.add_argument("clip")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("convert", help="read a BVH and write it again, optionally resampled", formatter_class=fmt)
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--fps", type=float, default=None, help="resample to this frame rate")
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
                   help="clips shorter than this (at the target fps) are dropped (default: window // 3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the split by clip")
    p.add_argument("--workers", type=int, default=None, help="parallel parser processes (default: CPU count)")
    p.set_defaults(func=cmd_prepare)

    p = sub.add_parser("train", help="train the diffusion model on a prepared dataset", formatter_class=fmt)
    p.add_argument("--data", required=True, help="a folder written by `kinetween prepare`")
    p.add_argument("--out", required=True, help="run folder (checkpoints last/ and best/, log.csv, loss.png)")
    p.add_argument("--config", default="small", help="preset: tiny, small or paper")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value, e.g. model.d_model=128 (repeatable)")
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=None, help="bfloat16 autocast")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda", "mps"])
    p.set_defaults(func=cmd_train)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KinetweenError as err:
        print(f"kinetween: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("kinetween: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
