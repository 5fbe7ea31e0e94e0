"""BVH parse speed of kinetween's ``load_bvh`` against bvhio on the same file, in MB/s (median of several runs).

    .venv/bin/python benchmarks/bvh_parse_speed.py [FILE] [--runs 7] [--target-mb 5]

Without FILE, a ~5 MB file is built in a temp dir by repeating the frames of a shipped clip (22 joints,
6 channels each). kinetween is timed from bytes on disk to a ``Motion`` (quaternions included); bvhio with
``readAsBvh`` (its parse, without its hierarchy conversion), so the ratio understates kinetween's lead. Other
processes on a shared machine slow both: compare figures from the same run only. The measurement itself is
``kinetween.bench.parse_speed``, which ``kinetween bench`` also reports.
"""

from __future__ import annotations

import argparse
import sys

from kinetween.bench import parse_speed


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("file", nargs="?", help="BVH file to parse (default: build one from a shipped clip)")
    parser.add_argument("--runs", type=int, default=7, help="timed runs of kinetween (bvhio gets half, at least 3)")
    parser.add_argument("--target-mb", type=float, default=5.0, help="size of the built file")
    parser.add_argument("--no-bvhio", action="store_true", help="time kinetween only")
    args = parser.parse_args(argv)

    r = parse_speed(args.file, runs=args.runs, target_mb=args.target_mb, bvhio=not args.no_bvhio)
    print(f"{r['file']}: {r['file_mb']:.2f} MB, {r['frames']} frames, {r['joints']} joints")
    print(f"{'kinetween load_bvh':19s}: {r['kinetween_mb_s']:7.1f} MB/s median of {r['runs']} "
          f"(best {r['kinetween_best_mb_s']:.1f}, CPU time {r['kinetween_cpu_mb_s']:.1f})")
    if r["note"]:
        print(r["note"], file=sys.stderr)
    if r["bvhio_mb_s"]:
        print(f"{'bvhio readAsBvh':19s}: {r['bvhio_mb_s']:7.1f} MB/s median of {r['bvhio_runs']} "
              f"(best {r['bvhio_best_mb_s']:.1f}, CPU time {r['bvhio_cpu_mb_s']:.1f})")
        print(f"{'ratio':19s}: {r['ratio']:7.1f}x (CPU time {r['kinetween_cpu_mb_s'] / r['bvhio_cpu_mb_s']:.1f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
