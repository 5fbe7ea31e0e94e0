"""``inbetween`` and ``stitch``: the command line made into the library's requests (``api.InbetweenRequest``,
``jobs.job_request``) and passed to ``api.run_inbetween`` / ``api.stitch``, which check, generate and write."""

from __future__ import annotations

from pathlib import Path

from kinetween.cli.args import FORMAT, add_rig_options, add_sampling_options, context, frames, int_in, previews, sample_config
from kinetween.config import MAX_OUTPUT_FRAMES, MAX_SAMPLES, METHODS, STITCH_CONTEXT
from kinetween.errors import KinetweenError
from kinetween.fileio import StagedFiles, check_outputs

JOINTS_HELP = ("key only these joints at these key frames, e.g. 40:legs,root (repeat, or separate with ';'); groups: "
               "all, root, root-position, legs, left-leg, right-leg, feet, arms, left-arm, right-arm, hands, head, "
               "spine, upper-body, lower-body, or joint names; other key frames stay whole poses")


def add_parsers(sub) -> None:
    p = sub.add_parser("inbetween", help="generate motion through key poses", formatter_class=FORMAT)
    p.add_argument("--clip", help="take the key poses from this BVH (resampled to the model's fps)")
    p.add_argument("--keyframes", type=frames("--keyframes"),
                   help="output frames whose poses are the key poses, e.g. 0-9,40")
    p.add_argument("--start-frame", type=int_in(0), default=0, help="source frame of --clip that is output frame 0")
    p.add_argument("--poses", help="a BVH whose every frame is a key pose")
    p.add_argument("--at", type=frames("--at"), help="output frame of each --poses frame, e.g. 0,30,55")
    p.add_argument("--jobs", help="a JSON list of {clip, start_frame, keyframes, out} or {poses, at, out} jobs")
    p.add_argument("--out", help="OUT.bvh (with --samples N: OUT_0.bvh ...)")
    p.add_argument("--length", type=int_in(1, MAX_OUTPUT_FRAMES), default=None,
                   help="output frames (default: up to the last key frame; longer extrapolates past it)")
    p.add_argument("--samples", type=int_in(1, MAX_SAMPLES), default=1)
    p.add_argument("--joints", action="append", metavar="FRAMES:GROUPS", help=JOINTS_HELP)
    p.add_argument("--path", metavar="PATH.csv", help="root path to follow: lines of frame, x, z[, yaw] (output "
                   "frames; x, z in the clip's units and world frame; yaw in degrees about +Y, 0 = facing +Z)")
    p.add_argument("--path-from", metavar="CLIP", help="follow the root path (and facing) of this clip, resampled to "
                   "the model's fps, from output frame 0")
    p.add_argument("--path-no-facing", action="store_true", help="with --path-from, take the ground path only")
    p.add_argument("--fix-feet", action="store_true", help="lock planted feet (two-bone IK on the legs; key poses "
                   "kept)")
    add_rig_options(p)
    add_sampling_options(p)
    p.set_defaults(func=cmd_inbetween)

    p = sub.add_parser("stitch", help="join clips with generated transitions", formatter_class=FORMAT)
    p.add_argument("clips", nargs="+")
    p.add_argument("--transition", type=int_in(1, MAX_OUTPUT_FRAMES), required=True,
                   help="new frames between clips, at the clips' rate")
    p.add_argument("--context", type=context, default=STITCH_CONTEXT,
                   help="key frames taken from each side (model frames)")
    p.add_argument("--keep-placement", action="store_true", help="do not move the next clip to continue the last")
    p.add_argument("--out", required=True)
    add_rig_options(p)
    add_sampling_options(p, methods=[*METHODS, "crossfade"])  # and the clip-rate crossfade (sampling/stitch.py)
    p.set_defaults(func=cmd_stitch)


def _requests(args) -> list:
    """The command line's requests: one from the flags, or one per job of ``--jobs``."""
    from kinetween.api import InbetweenRequest, check_motion_path
    from kinetween.jobs import job_request, read_jobs

    cfg = sample_config(args)
    common = dict(num_samples=args.samples, config=cfg, method=args.method, fix_feet=args.fix_feet,
                  path_facing=not args.path_no_facing, fps=args.fps, map=args.map,
                  reference_frame=args.reference_frame)
    if args.jobs:
        jobs = read_jobs(args.jobs)
        given = [k for k in ("clip", "poses", "keyframes", "at", "out", "joints", "path", "path_from") if getattr(args, k)]
        if given:
            raise KinetweenError(f"inbetween: --jobs takes the inputs from the job list; drop "
                                 f"--{given[0].replace('_', '-')}")
        return [job_request(job, number=i, length=args.length, seed=args.seed, **common)
                for i, job in enumerate(jobs, start=1)]
    if not args.out:
        raise KinetweenError("inbetween: --out is required")
    if not args.clip and not args.poses:
        raise KinetweenError("inbetween: give --clip with --keyframes, --poses with --at, or --jobs")
    if args.clip and args.poses:
        raise KinetweenError("inbetween: give --clip or --poses, not both")
    if args.clip and args.keyframes is None:
        raise KinetweenError("inbetween: --clip needs --keyframes (the output frames of its key poses, e.g. 0-9,40)")
    if args.poses and args.at is None:
        raise KinetweenError("inbetween: --poses needs --at (the output frame of each pose, e.g. 0,30,55)")
    check_motion_path(args.out, "--out")
    if args.path and args.path_from:
        raise KinetweenError("inbetween: give --path or --path-from, not both")
    if args.path_no_facing and not args.path_from:
        raise KinetweenError("inbetween: --path-no-facing goes with --path-from (a --path file has a yaw column "
                             "or not)")
    from kinetween.sampling.constraints import parse_joints_spec

    return [InbetweenRequest(clip=args.clip, keyframes=args.keyframes, start_frame=args.start_frame,
                             poses=args.poses, at=args.at, length=args.length, seed=args.seed,
                             joints=parse_joints_spec(args.joints, "--joints") if args.joints else None,
                             path=args.path, path_from=args.path_from, out=args.out, **common)]


def cmd_inbetween(args) -> int:
    from kinetween.api import check_outputs_of, load_model, run_inbetween

    requests = _requests(args)
    inputs = [args.jobs, args.checkpoint]
    check_outputs_of(requests, previews(args), inputs)  # before the model loads
    model = load_model(args.checkpoint, device=args.device)
    results = run_inbetween(model, requests, previews=previews(args), device=args.device, inputs=inputs)
    for r in results:
        print("wrote " + ", ".join(map(str, r.paths)))
    return 0


def cmd_stitch(args) -> int:
    from kinetween.api import check_motion_path, load_model, load_motion, resample, save_motion, stitch

    check_motion_path(args.out, "--out")
    check_outputs([args.out, *(Path(args.out).with_suffix(e) for e in previews(args))], [*args.clips, args.checkpoint, args.map])
    model = load_model(args.checkpoint, device=args.device)
    clips = [load_motion(c) for c in args.clips]
    m = stitch(model, clips, transition=args.transition, context=args.context, keep_placement=args.keep_placement,
               seed=args.seed, config=sample_config(args), method=args.method, device=args.device, map=args.map,
               reference_frame=args.reference_frame)
    if args.fps:
        m = resample(m, args.fps, "--fps")
    a = clips[0].num_frames
    with StagedFiles() as staged:  # the motion and its previews all or nothing
        staged.write(args.out, lambda tmp: save_motion(m, tmp))
        for ext in previews(args):
            from kinetween.render import render_motion

            scale = m.fps / clips[0].fps
            highlight = [min(int(round(h * scale)), m.num_frames - 1) for h in range(a, a + args.transition)]
            staged.write(Path(args.out).with_suffix(ext), lambda tmp: render_motion(m, tmp, highlight=highlight))
    print(f"wrote {args.out}: {m.num_frames} frames at {m.fps:g} fps")
    return 0
