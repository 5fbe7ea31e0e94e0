"""Commands on motion files that need no model: ``info``, ``convert``, ``render``, ``map`` (a rig's mapping onto
the model's body) and ``blender-addon``. None of them imports torch."""

from __future__ import annotations

import json

from kinetween.assets import BLENDER_ADDON
from kinetween.cli.args import FORMAT, fps, frames, int_in
from kinetween.errors import KinetweenError
from kinetween.fileio import check_outputs



def add_parsers(sub) -> None:
    p = sub.add_parser("blender-addon", help="write the Blender add-on (a .zip to install in Blender's preferences)",
                       formatter_class=FORMAT)
    p.add_argument("--out", default="kinetween_blender.zip", help="the .zip to write")
    p.set_defaults(func=cmd_blender_addon)

    p = sub.add_parser("info", help="joints, frames, fps, duration and channel layout of a BVH file",
                       formatter_class=FORMAT)
    p.add_argument("clip")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("convert", help="BVH or AMASS .npz in, BVH or glTF (.glb) out, optionally resampled",
                       formatter_class=FORMAT)
    p.add_argument("input")
    p.add_argument("output", help="OUT.bvh, OUT.glb or OUT.gltf")
    p.add_argument("--fps", type=fps, default=None, help="resample to this frame rate")
    p.add_argument("--body-model", default=None,
                   help="AMASS input: the subject's SMPL-H/SMPL-X model .npz for its bone lengths (default: neutral)")
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("map", help="how a clip's rig maps onto the model's body (the starting point of a --map file)",
                       formatter_class=FORMAT)
    p.add_argument("clip")
    p.add_argument("--map", default=None, help="check this mapping file against the clip instead of detecting one")
    p.add_argument("--out", default=None, help="write the mapping as JSON (edit it, then pass it as --map)")
    p.set_defaults(func=cmd_map)

    p = sub.add_parser("render", help="stick-figure preview as GIF, MP4 or a PNG strip", formatter_class=FORMAT)
    p.add_argument("clip")
    p.add_argument("--out", required=True, help="OUT.gif, OUT.mp4 or OUT.png")
    p.add_argument("--highlight", type=frames("--highlight"), default=None, help="frames drawn in red, e.g. 0-9,40")
    p.add_argument("--fps", type=fps, default=None, help="resample before rendering")
    p.add_argument("--panels", type=int_in(1, 64), default=8, help="frames side by side in a PNG strip")
    p.set_defaults(func=cmd_render)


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


def cmd_blender_addon(args) -> int:
    import zipfile

    from kinetween.fileio import atomic_path

    if not str(args.out).lower().endswith(".zip"):
        raise KinetweenError(f"--out: {args.out}: the add-on is a .zip (Blender installs it from one)")
    files = sorted(BLENDER_ADDON.glob("*.py"))
    try:
        with atomic_path(args.out, ".zip") as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            for f in files:
                z.write(f, f"kinetween_addon/{f.name}")
    except OSError as err:  # a full disk: the write has no file name of its own
        from kinetween.errors import write_error

        raise write_error(args.out, err) from None
    print(f"wrote {args.out}: the kinetween add-on ({len(files)} files); install it in Blender with Edit > "
          "Preferences > Add-ons > Install (4.2+: Install from Disk)")
    return 0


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
