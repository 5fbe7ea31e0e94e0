"""``kinetween demo``: what the tool does, in one command, on clips shipped with the package.

1. In-betweens a 2-second gap in a real clip from its surrounding key poses (model and interpolation), and
   prints each method's error against the real motion;
2. stitches a run into a walk with a 1-second transition;
3. writes the BVH files, a GIF of each (key poses in red) and a side-by-side GIF: interpolation | model | truth.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from kinetween.api import SHIPPED_MODEL, inbetween_clip, load_bvh, load_model, save_bvh, stitch
from kinetween.data.kinematics import global_positions
from kinetween.sampling.inbetween import SampleConfig

CLIPS = SHIPPED_MODEL.parent / "clips"
GAP_CLIP = CLIPS / "dataset-1_kick_normal_001.bvh"
STITCH_CLIPS = (CLIPS / "dataset-2_run_active_001.bvh", CLIPS / "dataset-1_walk_happy_002.bvh")


def run_demo(out_dir, checkpoint=None, seed: int = 0, config: SampleConfig = SampleConfig(blend_frames=2),
             render: bool = True, progress: bool = True) -> dict:
    """Run the demo into ``out_dir``; returns the errors (cm) and the files written."""
    from kinetween.render import render_comparison, render_motion

    out_dir = Path(out_dir)
    t0 = time.time()
    steps = ["load model", "in-between (model)", "in-between (interpolation)", "stitch", "previews"]
    bar = tqdm(steps, desc="demo", disable=not progress, unit="stage")
    bar.set_postfix_str(steps[0])
    model = load_model(checkpoint)
    bar.update(1)
    clip = load_bvh(GAP_CLIP)
    fps = model.fps
    gap = int(round(2 * fps))  # a 2-second gap
    before = after = 10  # context frames on each side, as in the LaFAN1 set-up
    length = before + gap + after
    keys = list(range(before)) + list(range(before + gap, length))
    truth = clip.resample(fps).slice(0, length)
    bar.set_postfix_str(steps[1])
    [generated] = inbetween_clip(model, clip, keys, length=length, seed=seed, config=config)
    bar.update(1)
    bar.set_postfix_str(steps[2])
    [interpolated] = inbetween_clip(model, clip, keys, length=length, method="interpolation")
    bar.update(1)
    gap_frames = np.arange(before, before + gap)
    p_true = global_positions(truth)[gap_frames]
    errors = {name: float(np.linalg.norm(global_positions(m)[gap_frames] - p_true, axis=-1).mean())
              for name, m in (("model", generated), ("interpolation", interpolated))}
    bar.set_postfix_str(steps[3])
    run, walk = (load_bvh(p) for p in STITCH_CLIPS)
    transition = int(round(run.fps))  # one second at the clips' rate
    stitched = stitch(model, [run, walk], transition=transition, seed=seed, config=config)
    bar.update(1)
    files = {"inbetween": out_dir / "inbetween.bvh", "interpolation": out_dir / "interpolation.bvh",
             "truth": out_dir / "truth.bvh", "stitch": out_dir / "stitch.bvh"}
    save_bvh(generated, files["inbetween"])
    save_bvh(interpolated, files["interpolation"])
    save_bvh(truth, files["truth"])
    save_bvh(stitched, files["stitch"])
    bar.set_postfix_str(steps[4])
    if render:
        files["inbetween_gif"] = out_dir / "inbetween.gif"
        render_motion(generated, files["inbetween_gif"], highlight=keys)
        files["stitch_gif"] = out_dir / "stitch.gif"
        a = run.num_frames
        render_motion(stitched.resample(fps), files["stitch_gif"],
                      highlight=[f for f in range(stitched.resample(fps).num_frames)
                                 if not (a / 2 - 1 < f < (a + transition) / 2 + 1)])
        files["comparison_gif"] = out_dir / "comparison.gif"
        render_comparison([interpolated, generated, truth], ["interpolation", "kinetween", "truth"],
                          files["comparison_gif"], highlight=keys)
    bar.update(1)
    bar.close()
    return {"errors_cm": errors, "gap_frames": gap, "files": {k: str(v) for k, v in files.items()},
            "seconds": time.time() - t0}
