"""``kinetween bench``'s retarget section: what retargeting adds to one in-between on another rig.

The same request twice: ``api.inbetween_clip`` on a clip of another rig (the key poses go onto the model's body,
the in-between is made there and comes back onto the rig, every key exact on every joint) and on that clip's
motion already on the body (``RigContext.to_body`` of the whole clip: same key poses, same seed, nothing to
retarget). Both are timed in turns, ``repeats`` times each, medians reported; on the rig twice, once with the
rig context made afresh (a clip seen for the first time: mapping, plan and limb calibration, which runs forward
kinematics on the whole clip) and once with it kept from the call before (``sampling.on_rig`` keeps the last few:
the same clip in-betweened again, and the check run before writing). The stages are also timed alone (their own
medians), so the overhead can be read without the model's run-to-run noise.

The clip: ``--rig-clip`` / ``BenchPlan.rig_clip``, else ``cmu_131/131_01.bvh`` of the shared data folder above
the package when there is one (31 CMU joints, CMU units, 120 fps), else the shipped sample clip on a renamed
rig ("rig:" before every joint name: the mapping, the plan and both directions run, on 22 joints).
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch

from kinetween.assets import SAMPLE_CLIP

KEYS = list(range(10)) + [74]  # a 75-frame in-between: 10 context frames and the target frame, as in the docs
SHARED_CLIP = Path("cmu_131") / "131_01.bvh"


def default_rig_clip():
    """(the bench's clip of another rig, its label): see the module's docstring."""
    from kinetween.data.bvh import load_bvh
    from kinetween.data.motion import Motion

    here = Path(__file__).resolve()
    for d in here.parents:
        path = d / "shared" / "data" / SHARED_CLIP
        if path.is_file():
            return load_bvh(path), str(SHARED_CLIP)
    clip = load_bvh(SAMPLE_CLIP)
    sk = dataclasses.replace(clip.skeleton, names=tuple("rig:" + n for n in clip.skeleton.names))
    return Motion(sk, clip.fps, clip.local_rotations, clip.local_positions), f"{SAMPLE_CLIP.name} renamed 'rig:*'"


def _median_ms(times) -> float:
    return 1000.0 * statistics.median(times)


def retarget_speed(model, clip=None, label: str | None = None, repeats: int = 7) -> dict:
    """Milliseconds of one 75-frame in-between (keys ``KEYS``, seed 0) on ``clip`` (another rig's Motion; default
    ``default_rig_clip()``) and on its motion on the body, medians of ``repeats`` runs each, and of the
    retargeting stages alone; the overheads in per cent of the call on the body."""
    import kinetween.api as api
    from kinetween.data.bvh import load_bvh, save_bvh
    from kinetween.data.motion import Motion
    from kinetween.sampling.on_rig import clear_context_cache, rig_context

    if clip is None:
        clip, label = default_rig_clip()
    elif not hasattr(clip, "skeleton"):
        clip, label = load_bvh(clip), label or Path(clip).name
    ctx = rig_context(model, clip, where=label or "rig clip")
    if ctx is None:
        from kinetween.errors import ConfigError

        raise ConfigError(f"bench: rig clip {label}: on the model's own skeleton, nothing to retarget")
    body_clip = ctx.to_body(clip)
    load_start = list(os.getloadavg())

    def call(c):
        with torch.inference_mode():
            return api.inbetween_clip(model, c, KEYS, seed=0)[0]

    out_rig, out_body = call(clip), call(body_clip)  # warm-up (first-call costs), and the outputs to write
    first, again, on_body = [], [], []
    for _ in range(repeats):
        clear_context_cache()
        for times, c in ((first, clip), (again, clip), (on_body, body_clip)):
            t = time.perf_counter()
            call(c)
            times.append(time.perf_counter() - t)

    # The stages alone, as the rig call runs them (api.inbetween_clip -> sampling.on_rig).
    source = clip.resample(model.fps)
    poses = Motion(clip.skeleton, model.fps, source.local_rotations[KEYS], source.local_positions[KEYS])
    stages = {"context, first time (mapping, plan, limb calibration, floor)": [],
              "context, kept from the call before": [], "key poses onto the body": [],
              "in-between back onto the rig (keys exact)": []}
    fns = (lambda: (clear_context_cache(), rig_context(model, clip, floor_from=source)),
           lambda: rig_context(model, clip, floor_from=source), lambda: ctx.to_body(poses),
           lambda: ctx.to_rig(out_body, poses, KEYS))
    ctx.to_rig(out_body, poses, KEYS)
    cpu = {k: [] for k in stages}
    for _ in range(3 * repeats):  # cheap: more runs
        for (name, times), fn in zip(stages.items(), fns):
            t, c = time.perf_counter(), time.process_time()
            fn()
            times.append(time.perf_counter() - t)
            cpu[name].append(time.process_time() - c)
    with tempfile.TemporaryDirectory() as tmp:
        writes = {"rig": [], "body": []}
        for _ in range(repeats):
            for name, m in (("rig", out_rig), ("body", out_body)):
                t = time.perf_counter()
                save_bvh(m, Path(tmp) / f"{name}.bvh")
                writes[name].append(time.perf_counter() - t)
    body_ms = _median_ms(on_body)
    stage_ms = {k: _median_ms(v) for k, v in stages.items()}
    retarget_first = sum(v for k, v in stage_ms.items() if k != "context, kept from the call before")
    retarget_again = sum(v for k, v in stage_ms.items() if k != "context, first time (mapping, plan, limb "
                                                                 "calibration, floor)")
    return {"clip": label, "frames": clip.num_frames, "fps": clip.fps, "joints": clip.skeleton.num_joints,
            "keys": KEYS, "length": KEYS[-1] + 1, "repeats": repeats,
            "rig_first_ms": _median_ms(first), "rig_again_ms": _median_ms(again), "body_ms": body_ms,
            "overhead_first_pct": 100.0 * (_median_ms(first) - body_ms) / body_ms,
            "overhead_again_pct": 100.0 * (_median_ms(again) - body_ms) / body_ms,
            "stages_ms": stage_ms, "stages_cpu_ms": {k: _median_ms(v) for k, v in cpu.items()},
            "retarget_first_ms": retarget_first, "retarget_again_ms": retarget_again,
            "stages_first_pct": 100.0 * retarget_first / body_ms, "stages_again_pct": 100.0 * retarget_again / body_ms,
            "write_rig_ms": _median_ms(writes["rig"]), "write_body_ms": _median_ms(writes["body"]),
            "loadavg_start": load_start, "loadavg_end": list(os.getloadavg())}


def retarget_section(plan, checkpoint, notes: list, print_fn=None) -> dict:
    """bench_retarget.retarget_speed with the shipped model (or ``checkpoint``; without either, the small preset
    with random weights: the same speed)."""
    from kinetween.api import SHIPPED_MODEL, load_model
    from kinetween.assets import CLIPS
    from kinetween.bench_sampling import random_model

    if checkpoint is not None or (SHIPPED_MODEL / "config.json").exists():
        model = load_model(checkpoint)
    else:
        from kinetween.data.dataset import load_dataset
        from kinetween.data.prepare import prepare

        notes.append(f"no shipped model at {SHIPPED_MODEL}: the retarget figures use the small preset with random "
                     "weights (same speed)")
        with tempfile.TemporaryDirectory(prefix="kinetween-bench-") as tmp:
            prepare([CLIPS], Path(tmp) / "data", workers=1, progress=False)
            model = random_model("small", load_dataset(Path(tmp) / "data"))
    r = retarget_speed(model, plan.rig_clip, repeats=plan.retarget_repeats)
    if print_fn:
        print_fn(f"  retarget on {r['clip']}: body {r['body_ms']:.1f} ms, rig {r['rig_first_ms']:.1f} ms first, "
                 f"{r['rig_again_ms']:.1f} ms again")
    return r


def format_lines(result: dict) -> list[str]:
    r = result.get("retarget")
    if not r:
        return []
    lines = ["", f"Retargeting: one {r['length']}-frame in-between (keys 0-9 and {r['keys'][-1]}, seed 0) on "
             f"{r['clip']} ({r['joints']} joints, {r['frames']} frames at {r['fps']:g} fps) against the same "
             f"request on the body, median of {r['repeats']} runs each (load average {r['loadavg_start'][0]:.2f}, "
             f"{r['loadavg_end'][0]:.2f})",
             f"  on the body {r['body_ms']:.1f} ms; on the rig {r['rig_first_ms']:.1f} ms the first time "
             f"({r['overhead_first_pct']:+.1f}%), {r['rig_again_ms']:.1f} ms again on the same clip "
             f"({r['overhead_again_pct']:+.1f}%)",
             f"  the stages alone (median of {3 * r['repeats']} runs): {r['retarget_first_ms']:.2f} ms the first "
             f"time ({r['stages_first_pct']:.1f}% of the call on the body), {r['retarget_again_ms']:.2f} ms again "
             f"({r['stages_again_pct']:.1f}%):"]
    lines += [f"    {k}: {v:.2f} ms ({r['stages_cpu_ms'][k]:.2f} ms CPU)" for k, v in r["stages_ms"].items()]
    lines.append(f"  writing the output BVH: {r['write_rig_ms']:.2f} ms on the rig, {r['write_body_ms']:.2f} ms on "
                 "the body")
    return lines
