"""The training skeleton in disguise, in-betweened through the public API the CLI uses, as other_rigs.py scores rigs.

    PYTHONPATH=src python benchmarks/disguised_rigs.py [--windows 8] [--rigs mixamo,all,...]

The five sample clips (the training skeleton) are turned into other rigs by the builders of tests/test_retarget.py
(Mixamo names, a split spine, a twist bone, fingers, bones along Y, an A-pose rest, metres, Z-up, all at once) and
in-betweened by ``api.inbetween_clip`` (seed 0, one sample) on other_rigs.py's windows (10 past key frames, a gap of
5 / 15 / 30, the target), model and interpolation, scored on the mapped joints: MPJPE over the gap, in cm at
1.75 m. The first line is the clips themselves (the body path). The motion is the same on every line, so a rig
that scores worse than the first line is one whose retargeting shows the model rotations it was not trained on.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent / "tests")]

import kinetween.api as api  # noqa: E402
from kinetween.data.bvh import load_bvh  # noqa: E402
from other_rigs import GAPS, score, windows  # noqa: E402
from test_retarget import VARIANTS  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--windows", type=int, default=8)
    ap.add_argument("--rigs", default=",".join(VARIANTS), help=f"comma-separated, of: {', '.join(VARIANTS)}")
    ap.add_argument("--checkpoint", default=None, help="a checkpoint folder (default: the shipped model)")
    args = ap.parse_args()
    model = api.load_model(args.checkpoint)
    samples = [load_bvh(f) for f in sorted((HERE.parent / "tests" / "fixtures" / "real").glob("*.bvh"))]
    print(f"{args.windows} windows per gap over the {len(samples)} sample clips; MPJPE over the gap, cm at 1.75 m; "
          "model vs interpolation")
    for rig in ["itself", *args.rigs.split(",")]:
        clips = samples if rig == "itself" else [VARIANTS[rig](c) for c in samples]
        cells = []
        for gap in GAPS:
            res = {"model": [], "interpolation": []}
            for i, start in windows(clips, model.fps, gap, args.windows):
                for method in res:
                    res[method].append(score(model, clips[i], start, gap, method)[0])
            m, b = np.mean(res["model"]), np.mean(res["interpolation"])
            cells.append(f"gap {gap}: {m * 175:.1f} vs {b * 175:.1f} cm ({m / b:.2f}x)")
        print(f"{rig:<14} " + " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
