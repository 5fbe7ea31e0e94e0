"""``kinetween bench``'s parse and prepare sections: MB/s of ``load_bvh`` (against bvhio's parser on the same file) and
the seconds ``prepare`` takes per minute of motion."""

from __future__ import annotations

import statistics
import tempfile
import time
import warnings
from pathlib import Path

from kinetween.assets import CLIPS, SAMPLE_CLIP
from kinetween.bench_timing import timed

PARSE_SAMPLE = SAMPLE_CLIP


def build_large_file(sample: Path, out: Path, target_mb: float) -> Path:
    """Write ``sample``'s hierarchy followed by its frames repeated until the file is about target_mb."""
    text = Path(sample).read_text()
    head, _, rest = text.partition("\nMOTION")
    lines = rest.splitlines()
    frame_time = next(ln for ln in lines if ln.strip().lower().startswith("frame time"))
    frames = [ln for ln in lines[lines.index(frame_time) + 1:] if ln.strip()]
    per_frame = sum(len(f) + 1 for f in frames) / len(frames)
    count = max(1, int(target_mb * 1e6 / per_frame))
    body = [frames[i % len(frames)] for i in range(count)]
    Path(out).write_text(f"{head}\nMOTION\nFrames: {count}\n{frame_time.strip()}\n" + "\n".join(body) + "\n")
    return Path(out)


def parse_speed(path=None, runs: int = 7, target_mb: float = 5.0, bvhio: bool = True) -> dict:
    """MB/s of kinetween's ``load_bvh`` (bytes to a Motion, quaternions included) and of bvhio's ``readAsBvh``
    (its parse, without its hierarchy conversion) on the same file; without ``path`` a file of about
    ``target_mb`` is built by repeating the frames of a shipped clip."""
    from kinetween.data.bvh import load_bvh

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(path) if path else build_large_file(PARSE_SAMPLE, Path(tmp) / "large.bvh", target_mb)
        mb = path.stat().st_size / 1e6
        motion = load_bvh(path)  # warm-up (imports, page cache), and a check that it parses
        ours = timed(lambda: load_bvh(path), runs)
        out = {"file": path.name, "file_mb": mb, "frames": motion.num_frames, "joints": motion.skeleton.num_joints,
               "kinetween_mb_s": mb / ours["median"], "kinetween_best_mb_s": mb / ours["best"],
               "kinetween_cpu_mb_s": mb / ours["cpu"], "runs": runs, "bvhio_mb_s": None, "note": ""}
        if not bvhio:
            return out
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                import bvhio as bvhio_mod
        except ImportError:
            out["note"] = "bvhio not installed (pip install 'kinetween[test]'): no comparison"
            return out
        n = max(3, runs // 2)
        theirs = timed(lambda: bvhio_mod.readAsBvh(str(path)), n)
        out.update(bvhio_mb_s=mb / theirs["median"], bvhio_best_mb_s=mb / theirs["best"],
                   bvhio_cpu_mb_s=mb / theirs["cpu"], bvhio_runs=n, ratio=theirs["median"] / ours["median"])
    return out


def prepare_speed(sources=CLIPS, runs: int = 3) -> dict:
    """Seconds ``prepare`` (one worker) takes per minute of motion kept, median of ``runs``."""
    from kinetween.data.prepare import prepare

    times, summary = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            t0 = time.perf_counter()
            summary = prepare([sources], Path(tmp) / f"p{i}", workers=1, progress=False)
            times.append(time.perf_counter() - t0)
    minutes = sum(summary.minutes.values())
    sec = statistics.median(times)
    return {"files": summary.files, "minutes": minutes, "seconds": sec, "seconds_per_minute": sec / minutes,
            "runs": runs}
