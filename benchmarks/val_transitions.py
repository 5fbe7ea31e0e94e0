"""Quick validation check used to choose training and sampling settings: mean joint position error (cm) of a
checkpoint and of interpolation on the LaFAN1 transition set-up (10 past frames + a target, T = 5, 15, 30) over every
validation window of at least 41 frames, one sample per window.

    python benchmarks/val_transitions.py CHECKPOINT [STEPS] [pad|nopad] [--data datasets/bandai15]

`kinetween evaluate --split val` is the full benchmark; this is the fast check (about 20 s).
"""

from __future__ import annotations

import argparse

import torch

from kinetween.data.dataset import canonicalize_window, iterate_windows, load_dataset
from kinetween.data.features import features_to_positions
from kinetween.sampling.baselines import interpolation
from kinetween.sampling.inbetween import SampleConfig, generate_window
from kinetween.training.checkpoint import load_model


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint")
    ap.add_argument("steps", nargs="?", type=int, default=10)
    ap.add_argument("padding", nargs="?", default="pad", choices=["pad", "nopad"])
    ap.add_argument("--data", default="datasets/bandai15")
    args = ap.parse_args()
    ds, m = load_dataset(args.data, verify=False), load_model(args.checkpoint)
    W, pad_on = m.window, args.padding == "pad"
    wins = [canonicalize_window(b.features[i:i + 1, :41].double(), b.yaw[i:i + 1, :41].double(), 0)[0].float()
            for b in iterate_windows(ds, "val", 64) for i, n in enumerate(b.lengths.tolist()) if n >= 41]
    X = torch.stack(wins)
    print(len(X), "validation windows")
    parents = m.skeleton.parents
    for T in (5, 15, 30):
        L = 11 + T
        known = torch.zeros(len(X), W, X.shape[-1])
        known[:, :L] = X[:, :L]
        if not pad_on:  # frames after the target are unknown but present (as in training windows)
            known[:, L:] = X[:, L - 1:L]
        keys = torch.zeros(W, dtype=torch.bool)
        keys[:10] = True
        keys[10 + T] = True
        pad = torch.zeros(W, dtype=torch.bool)
        if pad_on:
            pad[L:] = True
        out = generate_window(m, known, keys, pad, SampleConfig(num_steps=args.steps), torch.Generator().manual_seed(0))
        base = interpolation(known, keys.expand(len(X), W))
        frames = slice(10, 10 + T)
        truth = features_to_positions(X[:, frames].double(), m.layout, parents)
        err = {name: (features_to_positions(y[:, frames].double(), m.layout, parents) - truth).norm(dim=-1).mean().item()
               for name, y in (("model", out), ("interpolation", base))}
        print(f"T={T}: model {err['model']:.2f} cm, interpolation {err['interpolation']:.2f} cm, "
              f"ratio {err['model'] / err['interpolation']:.2f}", flush=True)


if __name__ == "__main__":
    main()
