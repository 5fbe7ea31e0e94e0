"""The README's figures for the residual's baseline curves on their own (no model): linear interpolation against
the ``hermite`` (Catmull-Rom) curves of ``data/interpolation.py``, on the validation split — LaFAN1 L2P at 5 / 15 /
30 frames (the benchmark's windows and statistics) and the velocity pop at 10 random key poses of whole windows.

    python benchmarks/baseline_curves.py [--data datasets/bandai15]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from tqdm import tqdm

from kinetween.data.dataset import load_dataset
from kinetween.data.features import reference_frame
from kinetween.data.interpolation import hermite_interpolation, interpolation
from kinetween.evaluation import evaluate as EV
from kinetween.evaluation import metrics as M
from kinetween.evaluation.canonical import canonicalize
from kinetween.sampling.inbetween import SampleConfig


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="datasets/bandai15")
    args = ap.parse_args()
    ds = load_dataset(args.data)
    L = EV.CONTEXT + max(EV.TRANSITIONS) + 1
    windows = EV._windows(ds, L, L, EV.BENCH_STRIDE, 256, "val")
    stats = EV.position_stats(ds, "train", EV.CONTEXT - 1, 256)
    result = {"physical": {}}
    EV.BASELINES = dict(EV.BASELINES, hermite=hermite_interpolation)  # scored beside the benchmark's baselines
    with tqdm(disable=True) as bar:
        EV._benchmark(None, ds, windows, stats, dict(EV.QUICK, samples=1, examples=0), SampleConfig(),
                      torch.Generator().manual_seed(0), bar, result, [])
    b = result["inbetweening"]
    print(f"LaFAN1 L2P on {len(windows)} validation windows (ratio to linear interpolation):")
    for name in ("interpolation", "hermite"):
        cells = [f"{b[name][str(T)]['l2p']:.3f} ({b[name][str(T)]['l2p'] / b['interpolation'][str(T)]['l2p']:.2f}x)"
                 for T in EV.TRANSITIONS]
        print(f"  {name:14s}", "  ".join(cells))
    real = EV._windows(ds, ds.window, ds.window, None, 64, "val")
    mask = EV._random_masks(len(real), ds.window, 10, np.random.default_rng(0))
    frame = reference_frame(real, ds.layout, ds.skeleton.parents, 0)
    print(f"velocity pop at 10 random key poses of {len(real)} whole validation windows (m/s):")
    for name, x in (("real", real), ("interpolation", interpolation(real, mask)),
                    ("hermite", hermite_interpolation(real, mask))):
        pos = canonicalize(x, ds.layout, ds.skeleton, frame=frame).body_positions
        print(f"  {name:14s} {M.velocity_pop(pos, mask.numpy(), EV.UNIT_TO_M, ds.fps):.3f}")


if __name__ == "__main__":
    main()
