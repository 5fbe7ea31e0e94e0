"""Is the CMU rigs' level-with-interpolation result the retargeting's or the motion's? Bandai validation clips
of locomotion (walk, walk-turn, run, dash), carried onto the cmu_131 rig (``retarget.body_to_rig``: CMU joints,
rest pose and units), are in-betweened there through the CLI's path (``benchmarks/other_rigs.py``'s windows and
score: key poses back onto the body, generated, back onto the rig) and on the training skeleton itself.

    PYTHONPATH=src python benchmarks/walks_on_cmu_rig.py [--windows 3]

If the rig path cost the model its advantage, the ratio to interpolation would rise on the CMU rig; it does not
(docs/retargeting.md "Not yet").
"""

from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import other_rigs  # noqa: E402

import kinetween.api as api  # noqa: E402
from kinetween.data.bvh import load_bvh  # noqa: E402
from kinetween.data.retarget import body_to_rig, default_body, detect_mapping  # noqa: E402
from kinetween.data.splits import split_of_key  # noqa: E402

LOCOMOTION = ("walk", "walk-turn-left", "walk-turn-right", "walk-left", "walk-right", "walk-back", "run", "dash")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    here = Path(__file__).resolve().parents[1]
    shared = next((str(d / "shared" / "data") for d in here.parents if (d / "shared" / "data").is_dir()), None)
    ap.add_argument("--data", default=shared, help="the shared data folder (default: ../shared/data above the repo)")
    ap.add_argument("--windows", type=int, default=3, help="windows per clip and gap")
    args = ap.parse_args()
    model = api.load_model(None)
    cmu = load_bvh(Path(args.data) / "cmu_131" / "131_01.bvh")
    mapping = detect_mapping(cmu.skeleton)
    files = [f for f in sorted(glob.glob(str(Path(args.data) / "bandai_namco" / "**" / "*.bvh"), recursive=True))
             if split_of_key(Path(f).stem) == 1 and Path(f).stem.split("_")[1] in LOCOMOTION]
    body = default_body()
    print(f"{len(files)} Bandai validation clips of locomotion; {args.windows} windows each per gap; model fps "
          f"{model.fps:g}; MPJPE over the gap / standing height, model and interpolation")
    for gap in other_rigs.GAPS:
        res = {"training skeleton": [], "cmu_131 rig": []}
        for f in files:
            clip = load_bvh(f)
            on_cmu = body_to_rig(clip, mapping, cmu.slice(0, 1), body=body)  # the clip on the CMU rig
            for name, c in (("training skeleton", clip), ("cmu_131 rig", on_cmu)):
                for _, start in other_rigs.windows([c], model.fps, gap, args.windows):
                    res[name].append([other_rigs.score(model, c, start, gap, m)[0] for m in ("model", "interpolation")])
        print(f"gap {gap:2d}: " + " | ".join(f"{name} {np.mean(r, 0)[0]:.4f} vs {np.mean(r, 0)[1]:.4f} "
                                              f"({np.mean(r, 0)[0] / np.mean(r, 0)[1]:.2f}x)" for name, r in res.items()))


if __name__ == "__main__":
    main()
