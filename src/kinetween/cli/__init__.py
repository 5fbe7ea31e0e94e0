"""The ``kinetween`` command. Each subcommand parses its arguments, calls one library function (which checks, works
and writes atomically) and prints what it wrote; there is no math here. A module per group of commands:
``motion`` (info, convert, render, blender-addon), ``training`` (prepare, train, evaluate, train-evaluator),
``generate`` (inbetween, stitch), ``misc`` (demo, bench, serve); ``args`` has the argument types."""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from kinetween.cli import generate, misc, motion, training
from kinetween.cli.args import FORMAT, Parser
from kinetween.errors import KinetweenError, write_reason

# The library names its parameters (KinetweenError.param); on the command line they are flags.
FLAGS = {"keyframes": "--keyframes", "at": "--at", "length": "--length", "start_frame": "--start-frame",
         "num_samples": "--samples", "num_inference_steps": "--num-inference-steps", "eta": "--eta",
         "noise_scale": "--noise-scale", "sampler": "--sampler", "blend_frames": "--blend-frames",
         "transition": "--transition", "context": "--context", "method": "--method", "config": "--config",
         "override": "--set", "out_dir": "--out", "resume": "--resume", "batch_size": "--batch-size",
         "joints": "--joints", "path": "--path", "path_from": "--path-from", "fps": "--fps", "seed": "--seed",
         "reference_frame": "--reference-frame", "map": "--map"}


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="kinetween", formatter_class=FORMAT,
                    description="Motion in-betweening and stitching with a diffusion model.")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in (misc, motion, training, generate):  # the order of `kinetween --help`
        group.add_parsers(sub)
    return parser


def _warning_printer():
    """``warnings.showwarning`` for one command: a library warning as one ``kinetween: warning: ...`` line on
    stderr, each text once (not Python's two-line form, not once per sample or preview)."""
    seen = set()

    def show(message, category, filename, lineno, file=None, line=None):
        text = one_line(str(message))
        if text not in seen:
            seen.add(text)
            print(f"kinetween: warning: {text}", file=sys.stderr)

    return show


def _stdout_gone() -> int:
    """stdout closed by its reader (``kinetween ... | head``): no message, the shell's status for SIGPIPE."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the interpreter's last flush has nowhere to fail
    except (OSError, ValueError):
        pass
    return 141


def main(argv=None) -> int:
    parser = build_parser()
    shown = warnings.showwarning
    warnings.showwarning = _warning_printer()
    try:
        args = parser.parse_args(argv)
        rc = args.func(args)
        sys.stdout.flush()
        return rc
    except BrokenPipeError:
        return _stdout_gone()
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
    finally:
        warnings.showwarning = shown


def one_line(message: str, limit: int = 1000) -> str:
    message = " ".join(message.split())
    return message if len(message) <= limit else message[:limit - 3] + "..."
