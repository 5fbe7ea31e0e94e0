"""The ``kinetween`` command. Each subcommand parses its arguments, calls one library function (which checks, works
and writes atomically) and prints what it wrote; there is no math here. A module per group of commands:
``motion`` (info, convert, render, blender-addon), ``training`` (prepare, train, evaluate, train-evaluator),
``generate`` (inbetween, stitch), ``misc`` (demo, bench, serve); ``args`` has the argument types."""

from __future__ import annotations

import argparse
import sys

from kinetween.cli import generate, misc, motion, training
from kinetween.cli.args import FORMAT, Parser
from kinetween.errors import KinetweenError, write_reason

# The library names its parameters (KinetweenError.param); on the command line they are flags.
FLAGS = {"keyframes": "--keyframes", "at": "--at", "length": "--length", "start_frame": "--start-frame",
         "num_samples": "--samples", "num_inference_steps": "--num-inference-steps", "eta": "--eta",
         "noise_scale": "--noise-scale", "sampler": "--sampler", "blend_frames": "--blend-frames",
         "transition": "--transition", "context": "--context", "method": "--method", "config": "--config",
         "override": "--set", "out_dir": "--out", "resume": "--resume", "batch_size": "--batch-size",
         "joints": "--joints", "path": "--path", "path_from": "--path-from", "fps": "--fps", "seed": "--seed"}


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="kinetween", formatter_class=FORMAT,
                    description="Motion in-betweening and stitching with a diffusion model.")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in (misc, motion, training, generate):  # the order of `kinetween --help`
        group.add_parsers(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return args.func(args)
    except KinetweenError as err:
        print(f"kinetween: error: {one_line(err.named(FLAGS))}", file=sys.stderr)
        return 1
    except OSError as err:  # an I/O failure no library function turned into a KinetweenError
        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        print(f"kinetween: error: {one_line(where + write_reason(err))}", file=sys.stderr)
        return 1
    except MemoryError:
        print("kinetween: error: out of memory", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("kinetween: interrupted", file=sys.stderr)
        return 130


def one_line(message: str, limit: int = 1000) -> str:
    message = " ".join(message.split())
    return message if len(message) <= limit else message[:limit - 3] + "..."
