"""Argument types and the options several commands share: every value is checked when the command line is read
(argparse reports "argument --x: ..."), with the limits and defaults of ``kinetween.config``."""

from __future__ import annotations

import argparse
import math

from kinetween.config import (MAX_CONTEXT, MAX_OUTPUT_FRAMES, MAX_SEED, MAX_STEPS, METHODS, SAMPLER_NAMES,
                              SampleConfig)
from kinetween.errors import KeyframeError, KinetweenError, quote
from kinetween.fileio import MAX_FPS, MIN_FPS

FORMAT = argparse.ArgumentDefaultsHelpFormatter


def int_in(lo: int, hi: int | None = None):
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


def float_in(lo: float, hi: float, *, low_open: bool = False, what: str = "a number"):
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


fps = float_in(MIN_FPS, MAX_FPS, what="a frame rate")
seed = int_in(0, MAX_SEED)
context = int_in(1, MAX_CONTEXT)


def frames(what: str):
    """A frame list ("0-9,40"), read by the library's one parser (``diffusion.keyframes.parse_frame_spec``)."""
    def parse(text):
        from kinetween.diffusion.keyframes import parse_frame_spec  # numpy: only when a frame list is given

        try:
            return parse_frame_spec(text, what)
        except KeyframeError as err:
            raise argparse.ArgumentTypeError(str(err).removeprefix(f"{what}: ")) from None
    parse.__name__ = "frame list"
    return parse


def device(text):
    """cpu, or cuda / cuda:N / mps when this machine has them (else the error says what it has)."""
    text = str(text).strip()
    if text == "cpu":
        return text
    import torch  # only to ask for a device other than the CPU

    cuda = torch.cuda.device_count() if torch.cuda.is_available() else 0
    mps = getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available()
    kind, colon, index = text.partition(":")
    ok = (kind == "cuda" and cuda > 0 and (not colon or (index.isdigit() and int(index) < cuda))) or \
         (text == "mps" and mps)
    if not ok:
        have = ["cpu"] + ([f"cuda (cuda:0..cuda:{cuda - 1})"] if cuda else []) + (["mps"] if mps else [])
        raise argparse.ArgumentTypeError(f"{quote(text)} is not available on this machine; available: {', '.join(have)}")
    return text


class Parser(argparse.ArgumentParser):
    """Argument errors are one line (no usage block), naming the argument. A value the argument types reject is a
    KinetweenError like any other bad input (exit status 1); a malformed command line is argparse's (status 2)."""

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


def add_device(p, help: str = "cpu, cuda, cuda:N or mps (where available)") -> None:
    p.add_argument("--device", type=device, default="cpu", help=help)


def add_sampler_args(p) -> None:
    """The sampling settings shared by inbetween, stitch and evaluate; the defaults are ``SampleConfig``'s."""
    default = SampleConfig()
    p.add_argument("--sampler", default=default.sampler, choices=list(SAMPLER_NAMES))
    p.add_argument("--num-inference-steps", type=int_in(0, MAX_STEPS), default=default.num_inference_steps,
                   help="sampling steps (0 = all of the model's diffusion steps)")
    p.add_argument("--eta", type=float_in(0.0, 1.0), default=default.eta, help="DDIM stochasticity (ddim only)")
    p.add_argument("--noise-scale", type=float_in(0.0, 2.0), default=default.noise_scale,
                   help="scale of the starting noise, a temperature: below 1 is less varied and closer to the "
                   "likeliest motion (0 = the same motion for every seed)")
    p.add_argument("--blend-frames", type=int_in(0, MAX_OUTPUT_FRAMES), default=default.blend_frames,
                   help="frames over which the final key-pose correction is spread")
    p.add_argument("--no-plant-feet", dest="plant_feet", action="store_false",
                   help="keep the sample's own foot drift: by default the toes it plants are held still by its leg "
                   "rotations (docs/sampling.md \"Planted feet\"; planting by default: %(default)s)")
    p.add_argument("--no-smooth-keys", dest="smooth_keys", action="store_false",
                   help="keep the sample's own kink at each key pose: by default its generated frames are corrected "
                   "so that each key is passed as smoothly as the motion around it (docs/sampling.md \"Smooth keys\")")
    p.add_argument("--seed", type=seed, default=0)


def add_rig_options(p) -> None:
    """Another rig than the model's (inbetween, stitch): its mapping onto the body and its reference pose."""
    p.add_argument("--map", default=None, metavar="MAP.json",
                   help="joint mapping of the clip's rig onto the model's body (default: detected; see "
                   "`kinetween map`)")
    p.add_argument("--reference-frame", type=int_in(0, MAX_OUTPUT_FRAMES * 100), default=None, metavar="N",
                   help="a frame of the clip as the rig's reference pose (default: its rest pose)")


def add_sampling_options(p, methods=METHODS) -> None:
    """What inbetween and stitch share: the model, the method, the sampler, the written output."""
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the model shipped with kinetween)")
    p.add_argument("--method", default="model", choices=list(methods))
    p.add_argument("--impute", action="store_true", help="also impose the noised key poses at every step")
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast")
    p.add_argument("--fps", type=fps, default=None, help="write the output resampled to this rate")
    p.add_argument("--gif", action="store_true", help="also write a GIF preview (key poses in red)")
    p.add_argument("--mp4", action="store_true", help="also write an MP4 preview")
    add_device(p)
    add_sampler_args(p)  # last, as `--help` has always listed them


def sample_config(args) -> SampleConfig:
    """The command line's sampling settings as the library's config (``SampleConfig.from_options``)."""
    return SampleConfig.from_options(sampler=args.sampler, num_inference_steps=args.num_inference_steps,
                                     eta=args.eta, noise_scale=args.noise_scale, blend_frames=args.blend_frames,
                                     impute=getattr(args, "impute", False), bf16=getattr(args, "bf16", False),
                                     plant_feet=args.plant_feet, smooth_keys=args.smooth_keys)


def previews(args) -> tuple[str, ...]:
    """The preview files asked for, by extension."""
    return tuple(ext for flag, ext in ((args.gif, ".gif"), (args.mp4, ".mp4")) if flag)
