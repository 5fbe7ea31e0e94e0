"""``kinetween demo``: what the tool does, in one command, on clips shipped with the package.

1. In every shipped clip (``assets/clips/*.bvh``) in-betweens a gap after 10 context frames, with 10 frames after
   it as key poses too: a 2-second gap, or the longest that fits a clip too short for one. Model and
   interpolation go through the public call (``api.inbetween_clip``, the library's default sampling settings)
   and are scored against the real motion with the evaluation metrics (mean joint position error on the gap,
   cm); the summary gives each clip and the mean over clips;
2. stitches a run into a walk with a 1-second transition;
3. writes the BVH files of every gap (model, interpolation, truth) and the stitch, and GIFs of one example (key
   poses in red; a side-by-side interpolation | model | truth) and of the stitch;
4. samples the example's gap three times (seeds seed .. seed + 2; ``variants.gif``, side by side) with the context
   frames and only the gap's last pose as keys, so the keys leave the model a choice of how to arrive (with 10 key
   frames after the gap the d 128 model's variants were nearly one motion: 0.45 cm apart on the kick), and says how far apart the
   variants are (on average and at the joint and frame where they differ most) and how close each is to the real
   motion; then the same at noise scale 1, the most varied setting (``variants_noise1.gif``): at the default the
   shipped model is sure of this gap (about 0.4 cm apart), so the demo also shows what the variety knob gives.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from kinetween.api import inbetween_clip, load_bvh, load_model, save_bvh, stitch
from kinetween.assets import CLIPS, SAMPLE_CLIP
from kinetween.config.sample import SampleConfig
from kinetween.data.kinematics import global_positions
from kinetween.evaluation.metrics import mean_position_error

PREVIEW_CLIP = SAMPLE_CLIP
STITCH_CLIPS = (CLIPS / "dataset-2_run_active_001.bvh", CLIPS / "dataset-1_walk_happy_002.bvh")
CONTEXT = 10  # key frames before the gap and after it, as in the LaFAN1 set-up
GAP_SECONDS = 2.0
METHODS = ("model", "interpolation")
NUM_VARIANTS = 3  # samples of the preview clip's gap, seeds seed .. seed + 2


def variant_keys(plan: dict) -> list[int]:
    """The variants' key frames: the context before the gap and the gap's last pose only (its end, not its exit)."""
    return list(range(CONTEXT)) + [CONTEXT + plan["gap"]]


def gap_plan(num_frames: int, fps: float) -> dict | None:
    """Frames of a clip (at the model's fps) -> {"gap", "length", "keys", "shortened"}: a 2 s gap after CONTEXT
    frames, CONTEXT key frames after it; shortened to what fits; None when not even one gap frame fits."""
    want = int(round(GAP_SECONDS * fps))
    gap = min(want, num_frames - 2 * CONTEXT)
    if gap < 1:
        return None
    length = 2 * CONTEXT + gap
    return {"gap": gap, "length": length, "shortened": gap < want,
            "keys": list(range(CONTEXT)) + list(range(CONTEXT + gap, length))}


def gap_error_cm(motion, truth, gap: int) -> float:
    """Mean joint position error (data units: cm) of ``motion`` against ``truth`` on the gap frames."""
    frames = np.arange(CONTEXT, CONTEXT + gap)
    return mean_position_error(global_positions(motion)[frames], global_positions(truth)[frames])


def run_demo(out_dir, checkpoint=None, seed: int = 0, config=None, render: bool = True,
             progress: bool = True) -> dict:
    """Run the demo into ``out_dir``. ``config``: a SampleConfig (None: the library's defaults). Returns
    {"clips": [{clip, frames, gap_frames, gap_seconds, shortened, errors_cm: {model, interpolation}, files}],
    "mean_cm": {model, interpolation} (mean over clips), "skipped", "fps", "files", "seconds"}."""
    from kinetween.render import render_comparison, render_motion

    out_dir = Path(out_dir)
    t0 = time.time()
    clips = sorted(CLIPS.glob("*.bvh"))
    steps = ["load model"] + [f"in-between {p.stem}" for p in clips] + ["stitch", "previews"]
    bar = tqdm(steps, desc="demo", disable=not progress, unit="stage")
    bar.set_postfix_str(steps[0])
    model = load_model(checkpoint)
    sampling = {} if config is None else {"config": config}
    fps = model.fps
    bar.update(1)
    rows, skipped, files, preview, variants, variant_info = [], [], {}, None, {}, {}
    for path in clips:
        bar.set_postfix_str(f"in-between {path.stem}")
        clip = load_bvh(path)
        truth_full = clip.resample(fps)
        plan = gap_plan(truth_full.num_frames, fps)
        if plan is None:
            skipped.append({"clip": path.stem, "frames": truth_full.num_frames,
                            "why": f"shorter than the {2 * CONTEXT + 1} frames a gap needs"})
            bar.update(1)
            continue
        length, keys, gap = plan["length"], plan["keys"], plan["gap"]
        truth = truth_full.slice(0, length)
        [generated] = inbetween_clip(model, clip, keys, length=length, seed=seed, **sampling)
        [interpolated] = inbetween_clip(model, clip, keys, length=length, method="interpolation")
        motions = {"model": generated, "interpolation": interpolated, "truth": truth}
        clip_files = {}
        for name, m in motions.items():
            clip_files[name] = out_dir / f"{path.stem}_{'kinetween' if name == 'model' else name}.bvh"
            save_bvh(m, clip_files[name])
        rows.append({"clip": path.stem, "frames": length, "gap_frames": gap, "gap_seconds": gap / fps,
                     "shortened": plan["shortened"],
                     "errors_cm": {m: gap_error_cm(motions[m], truth, gap) for m in METHODS},
                     "files": {k: str(v) for k, v in clip_files.items()}})
        if path == PREVIEW_CLIP or (preview is None and path == clips[-1]):
            preview = (motions, keys)
            # Variants: the same gap with only its last pose after it, so the keys leave a choice; one file per seed,
            # at the sampling settings and at the full variety of noise scale 1.
            seeds, vkeys = [seed + i for i in range(NUM_VARIANTS)], variant_keys(plan)
            vtruth = truth_full.slice(0, vkeys[-1] + 1)
            varied = dataclasses.replace(config or SampleConfig(), noise_scale=1.0)
            for name, settings, tag in (("variants", sampling, ""), ("variants_noise1", {"config": varied}, "_noise1")):
                vs = [inbetween_clip(model, clip, vkeys, length=vtruth.num_frames, seed=s, **settings)[0]
                      for s in seeds]
                variant_info[name] = _spread(vs, vtruth, gap) | {"clip": path.stem, "seeds": seeds, "keys": vkeys}
                variants[name] = vs
                for s, v in zip(seeds, vs):
                    files[f"variant_{s}{tag}"] = out_dir / f"{path.stem}_kinetween_seed{s}{tag}.bvh"
                    save_bvh(v, files[f"variant_{s}{tag}"])
        bar.update(1)
    bar.set_postfix_str("stitch")
    run, walk = (load_bvh(p) for p in STITCH_CLIPS)
    transition = int(round(run.fps))  # one second at the clips' rate
    stitched = stitch(model, [run, walk], transition=transition, seed=seed, **sampling)
    files["stitch"] = out_dir / "stitch.bvh"
    save_bvh(stitched, files["stitch"])
    bar.update(1)
    bar.set_postfix_str("previews")
    if render and preview is not None:
        motions, keys = preview
        files["inbetween_gif"] = out_dir / "inbetween.gif"
        render_motion(motions["model"], files["inbetween_gif"], highlight=keys)
        files["comparison_gif"] = out_dir / "comparison.gif"
        render_comparison([motions["interpolation"], motions["model"], motions["truth"]],
                          ["interpolation", "kinetween", "truth"], files["comparison_gif"], highlight=keys)
        for name in variants:
            info = variant_info[name]
            files[f"{name}_gif"] = out_dir / f"{name}.gif"
            render_comparison(variants[name], [f"seed {s}" for s in info["seeds"]], files[f"{name}_gif"],
                              highlight=info["keys"])
    if render:
        files["stitch_gif"] = out_dir / "stitch.gif"
        a = run.num_frames
        s15 = stitched.resample(fps)
        render_motion(s15, files["stitch_gif"],
                      highlight=[f for f in range(s15.num_frames) if not (a / 2 - 1 < f < (a + transition) / 2 + 1)])
    bar.update(1)
    bar.close()
    mean = {m: float(np.mean([r["errors_cm"][m] for r in rows])) if rows else float("nan") for m in METHODS}
    return {"clips": rows, "mean_cm": mean, "skipped": skipped, "fps": fps, "context_frames": CONTEXT,
            "variants": variant_info.get("variants"), "variants_noise1": variant_info.get("variants_noise1"),
            "preview_clip": PREVIEW_CLIP.stem if preview is not None else None,
            "files": {k: str(v) for k, v in files.items()}, "seconds": time.time() - t0}


def format_summary(result: dict) -> str:
    """The lines ``kinetween demo`` prints: per clip and the mean over clips, model vs interpolation, in cm."""
    c = result["context_frames"]
    lines = [f"In-betweening a gap in each shipped clip ({c} key frames before it and {c} after, from the clip's "
             f"first frame, {result['fps']:g} fps); mean joint position error on the gap against the real motion:",
             f"  {'clip':<34} {'gap':>10}  {'kinetween':>9}  {'interpolation':>13}"]
    for r in result["clips"]:
        gap = f"{r['gap_frames']} f {r['gap_seconds']:.1f} s" + ("*" if r["shortened"] else " ")
        e = r["errors_cm"]
        lines.append(f"  {r['clip']:<34} {gap:>10}  {e['model']:6.2f} cm  {e['interpolation']:10.2f} cm")
    m = result["mean_cm"]
    lines.append(f"  {'mean over ' + str(len(result['clips'])) + ' clips':<34} {'':>10}  {m['model']:6.2f} cm  "
                 f"{m['interpolation']:10.2f} cm")
    if any(r["shortened"] for r in result["clips"]):
        lines.append("  * clip too short for a 2 s gap: the longest gap that fits")
    for s in result["skipped"]:
        lines.append(f"  skipped {s['clip']}: {s['why']}")
    for key, head in (("variants", "Variants of {clip}'s gap with only its last pose after it (seeds {seeds})"),
                      ("variants_noise1", "  at noise scale 1 (--noise-scale 1, the editor's Variety 1)")):
        v = result.get(key)
        if v:
            far = v["most_apart"]
            lines.append(head.format(clip=v["clip"], seeds=", ".join(map(str, v["seeds"])))
                         + f": {v['spread_cm']:.2f} cm apart on average, up to {far['cm']:.1f} cm ({far['joint']}, "
                         f"frame {far['frame']}); errors " + " / ".join(f"{e:.2f}" for e in v["errors_cm"])
                         + f" cm ({key}.gif)")
    return "\n".join(lines)


def _spread(variants, truth, gap: int) -> dict:
    """How far apart samples of one gap are (mean over pairs of the mean joint distance on the gap, and where two
    differ most) and each one's error against the real motion, in cm."""
    g = np.stack([global_positions(v)[CONTEXT:CONTEXT + gap] for v in variants])  # (variant, frame, joint, 3)
    pairs = [(a, b) for a in range(len(g)) for b in range(a + 1, len(g))]
    spread = float(np.mean([np.linalg.norm(g[a] - g[b], axis=-1).mean() for a, b in pairs]))
    apart = np.max([np.linalg.norm(g[a] - g[b], axis=-1) for a, b in pairs], axis=0)  # (frame, joint)
    frame, joint = np.unravel_index(int(np.argmax(apart)), apart.shape)
    return {"spread_cm": spread, "most_apart": {"cm": float(apart[frame, joint]), "frame": int(CONTEXT + frame),
                                                "joint": variants[0].skeleton.names[joint]},
            "errors_cm": [gap_error_cm(v, truth, gap) for v in variants]}
