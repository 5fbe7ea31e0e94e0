"""The README's figures for the residual's baseline curves on their own (no model): linear interpolation against
the ``hermite`` (Catmull-Rom) curves of ``data/interpolation.py``, on the validation split — LaFAN1 L2P at 5 / 15 /
30 frames (the benchmark's windows and statistics) and the velocity pop at 10 random key poses of whole windows.

    python benchmarks/baseline_curves.py [--data datasets/bandai15]
"""

from __future__ import annotations

import argparse

import numpy as np

from kinetween.data.dataset import load_dataset
from kinetween.data.features import reference_frame
from kinetween.data.interpolation import hermite_interpolation, interpolation
from kinetween.evaluation import benchmark as B
from kinetween.evaluation import metrics as M
from kinetween.evaluation.canonical import canonicalize, position_stats


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="datasets/bandai15")
    args = ap.parse_args()
    ds = load_dataset(args.data)
    windows = B.benchmark_windows(ds, "val", limit=256)
    stats = position_stats(ds, "train", B.CONTEXT - 1, 256)
    b = B.inbetweening_benchmark(None, ds, windows, stats,  # hermite scored beside the benchmark's baselines
                                 baselines=dict(B.BASELINES, hermite=hermite_interpolation))["inbetweening"]
    print(f"LaFAN1 L2P on {len(windows)} validation windows (ratio to linear interpolation):")
    for name in ("interpolation", "hermite"):
        cells = [f"{b[name][str(T)]['l2p']:.3f} ({b[name][str(T)]['l2p'] / b['interpolation'][str(T)]['l2p']:.2f}x)"
                 for T in B.TRANSITIONS]
        print(f"  {name:14s}", "  ".join(cells))
    real = B.split_windows(ds, "val", limit=64)
    mask = B.random_key_masks(len(real), ds.window, 10, np.random.default_rng(0))
    frame = reference_frame(real, ds.layout, ds.skeleton.parents, 0)
    print(f"velocity pop at 10 random key poses of {len(real)} whole validation windows (m/s):")
    for name, x in (("real", real), ("interpolation", interpolation(real, mask)),
                    ("hermite", hermite_interpolation(real, mask))):
        pos = canonicalize(x, ds.layout, ds.skeleton, frame=frame).body_positions
        print(f"  {name:14s} {M.velocity_pop(pos, mask.numpy(), B.UNIT_TO_M, ds.fps):.3f}")


if __name__ == "__main__":
    main()
