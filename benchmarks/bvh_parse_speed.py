"""BVH parse speed of kinetween's ``load_bvh`` against bvhio on the same file, in MB/s (median of several runs).

    .venv/bin/python benchmarks/bvh_parse_speed.py [FILE] [--runs 7] [--target-mb 5]

Without FILE, a ~5 MB file is built in a temp dir by repeating the frames of a real sample clip (22 joints,
6 channels each). kinetween is timed from bytes on disk to a ``Motion`` (quaternions included); bvhio with
``readAsBvh`` (its parse, without its hierarchy conversion), so the ratio understates kinetween's lead. Other
processes on a shared machine slow both: compare figures from the same run only.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

from kinetween.data.bvh import load_bvh

SAMPLE = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "real" / "dataset-1_kick_normal_001.bvh"


def build_large_file(sample: Path, out: Path, target_mb: float) -> Path:
    """Write ``sample``'s hierarchy followed by its frames repeated until the file is about target_mb."""
    text = sample.read_text()
    head, _, rest = text.partition("\nMOTION")
    lines = rest.splitlines()
    frame_time = next(ln for ln in lines if ln.strip().lower().startswith("frame time"))
    frames = [ln for ln in lines[lines.index(frame_time) + 1:] if ln.strip()]
    per_frame = sum(len(f) + 1 for f in frames) / len(frames)
    count = max(1, int(target_mb * 1e6 / per_frame))
    body = [frames[i % len(frames)] for i in range(count)]
    out.write_text(f"{head}\nMOTION\nFrames: {count}\n{frame_time.strip()}\n" + "\n".join(body) + "\n")
    return out


def timed(fn, runs: int) -> dict[str, float]:
    """Median and best wall-clock seconds, and median CPU seconds of this process (less sensitive to other
    processes competing for the cores; on an idle machine the two agree)."""
    wall, cpu = [], []
    for _ in range(runs):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {"median": statistics.median(wall), "best": min(wall), "cpu": statistics.median(cpu)}


def report(name: str, mb: float, t: dict[str, float], runs: int) -> None:
    print(f"{name:19s}: {mb / t['median']:7.1f} MB/s median of {runs} (best {mb / t['best']:.1f}, "
          f"CPU time {mb / t['cpu']:.1f})")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("file", nargs="?", help="BVH file to parse (default: build one from a real sample)")
    parser.add_argument("--runs", type=int, default=7, help="timed runs of kinetween (bvhio gets half, at least 3)")
    parser.add_argument("--target-mb", type=float, default=5.0, help="size of the built file")
    parser.add_argument("--no-bvhio", action="store_true", help="time kinetween only")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.file) if args.file else build_large_file(SAMPLE, Path(tmp) / "large.bvh", args.target_mb)
        mb = path.stat().st_size / 1e6
        motion = load_bvh(path)  # warm-up (imports, page cache), and a check that it parses
        print(f"{path.name}: {mb:.2f} MB, {motion.num_frames} frames, {motion.skeleton.num_joints} joints")
        ours = timed(lambda: load_bvh(path), args.runs)
        report("kinetween load_bvh", mb, ours, args.runs)
        if args.no_bvhio:
            return 0
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                import bvhio
        except ImportError:
            print("bvhio not installed: pip install 'kinetween[test]' for the comparison", file=sys.stderr)
            return 0
        runs = max(3, args.runs // 2)
        theirs = timed(lambda: bvhio.readAsBvh(str(path)), runs)
        report("bvhio readAsBvh", mb, theirs, runs)
        print(f"{'ratio':19s}: {theirs['median'] / ours['median']:7.1f}x (CPU time "
              f"{theirs['cpu'] / ours['cpu']:.1f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
