"""``demo``, ``bench`` and ``serve``: the shipped model on shipped clips, this machine's speed, the HTTP server."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kinetween.cli.args import FORMAT, add_device, float_in, int_in, seed


def add_parsers(sub) -> None:
    p = sub.add_parser("demo", help="in-between a gap and stitch two clips shipped with kinetween",
                       formatter_class=FORMAT)
    p.add_argument("--out", default="kinetween-demo", help="folder for the BVH files and GIFs")
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the shipped model)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--no-render", action="store_true", help="skip the GIF previews")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("bench", formatter_class=FORMAT,
                       help="speed of sampling, training, BVH parsing, prepare and retargeting on this machine")
    p.add_argument("--quick", action="store_true", help="fewer models, step counts and runs (about a minute)")
    p.add_argument("--json", default=None, metavar="OUT", help="also write the figures to this JSON file")
    p.add_argument("--checkpoint", default=None, help="time this checkpoint instead of the shipped model")
    p.add_argument("--only", default=None, metavar="SECTIONS", help="comma-separated sections to measure, of "
                   "sampling, training, parse, prepare, startup, server, retarget (default: all)")
    p.add_argument("--rig-clip", default=None, metavar="BVH", help="the retarget section's clip of another rig "
                   "(default: ../shared/data/cmu_131/131_01.bvh above the package when there, else the sample clip "
                   "on a renamed rig)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("serve", help="local HTTP server with the model loaded once: JSON API and a browser editor",
                       formatter_class=FORMAT)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (another than localhost makes the "
                   "server reachable from other machines: it then needs the token printed in its URL)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="a Host name the server answers besides localhost's and the bound address (repeatable)")
    p.add_argument("--port", type=int_in(0, 65535), default=8765, help="port (0: any free one)")
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the model shipped with kinetween)")
    p.add_argument("--open", action="store_true", help="open the editor in the default browser")
    p.add_argument("--max-upload-mb", type=float_in(0.0, 1024.0, low_open=True), default=16.0,
                   help="largest request body (an uploaded BVH) in MiB")
    p.add_argument("--client-timeout", type=float_in(0.0, 3600.0, low_open=True), default=argparse.SUPPRESS,
                   metavar="SECONDS", help="seconds a client has to send a request's headers, and before its body "
                   "must come at 64 KiB a second (default: 10, server/limits.py's Timeouts)")
    add_device(p)
    p.set_defaults(func=cmd_serve)


def cmd_demo(args) -> int:
    from kinetween.demo import format_summary, run_demo

    result = run_demo(args.out, checkpoint=args.checkpoint, seed=args.seed, render=not args.no_render)
    print(format_summary(result))
    written = [f for r in result["clips"] for f in r["files"].values()] + list(result["files"].values())
    print(f"wrote {len(written)} files to {args.out}: " + ", ".join(Path(f).name for f in written))
    print(f"done in {result['seconds']:.1f} s")
    return 0


def cmd_bench(args) -> int:
    import dataclasses

    from kinetween.bench import QUICK, BenchPlan, format_report, run_bench, write_json

    def progress(line):
        print(line, file=sys.stderr, flush=True)

    plan = QUICK if args.quick else BenchPlan()
    if args.only:
        plan = dataclasses.replace(plan, sections=tuple(s.strip() for s in args.only.split(",") if s.strip()))
    if args.rig_clip:
        plan = dataclasses.replace(plan, rig_clip=args.rig_clip)
    result = run_bench(plan, checkpoint=args.checkpoint, print_fn=progress)
    print(format_report(result))
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    return 0


def cmd_serve(args) -> int:
    from kinetween.server import serve

    return serve(args.host, args.port, checkpoint=args.checkpoint, device=args.device, open_browser=args.open,
                 upload_bytes=int(args.max_upload_mb * (1 << 20)), allow_hosts=args.allow_host,
                 client_timeout_s=getattr(args, "client_timeout", None), print_fn=lambda line: print(line, flush=True))
