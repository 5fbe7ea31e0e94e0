"""The LaFAN1 in-betweening benchmark split by the content of the clips the windows come from (the action in a
Bandai-Namco file name: ``dataset-1_dance-short_normal_001`` -> ``dance-short``), or with ``--by speed`` by how fast
the real motion moves (the mean joint speed over the last context frame and the 30 frames after it, in m/s), for
the shipped model or a checkpoint: one sample per window at the default sampler, L2P over interpolation's at 5 / 15
/ 30 frames, and each group's share of the windows. It shows where the model lags; it is a diagnostic, not a way
to choose settings (choose them on ``--split val``).

    python benchmarks/l2p_by_content.py [--data datasets/bandai15] [--split test] [--by content|speed]
                                        [--checkpoint CK] [--noise-scale S]
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
import torch

from kinetween.api import load_model
from kinetween.data.dataset import load_dataset, window_contents
from kinetween.evaluation.benchmark import (CONTEXT, TRANSITIONS, UNIT_TO_M, benchmark_windows,
                                            inbetweening_benchmark)
from kinetween.evaluation.canonical import global_poses, position_stats
from kinetween.sampling.inbetween import SampleConfig


def windows_by_content(ds, split: str) -> dict[str, torch.Tensor]:
    """The benchmark's windows (``benchmark_windows``: pieces every BENCH_STRIDE frames), grouped by content."""
    rows: list = []
    windows = benchmark_windows(ds, split, sources=rows)
    contents = window_contents(ds, split)
    groups = defaultdict(list)
    for piece, row in zip(windows, rows):
        groups[contents[row]].append(piece)
    return {k: torch.stack(v) for k, v in groups.items()}


# Mean joint speed bins (m/s): still gestures (a wave, a raised hand) sit under 0.1, walks above 1.2.
SPEED_BINS = ((0.0, 0.1, "still, < 0.1 m/s"), (0.1, 0.5, "slow, 0.1-0.5 m/s"), (0.5, 1.2, "moderate, 0.5-1.2 m/s"),
              (1.2, float("inf"), "fast, >= 1.2 m/s"))


def windows_by_speed(ds, split: str) -> dict[str, torch.Tensor]:
    """The benchmark's windows grouped by ``SPEED_BINS`` of the real motion's mean joint speed (every joint but the
    ground root) from the last context frame to the end of the longest gap."""
    windows = benchmark_windows(ds, split)
    _, P = global_poses(windows, ds.layout, ds.skeleton)
    P = P.numpy()[:, CONTEXT - 1:CONTEXT + TRANSITIONS[-1] + 1, 1:]
    speed = np.linalg.norm(np.diff(P, axis=1), axis=-1).mean(axis=(1, 2)) * ds.fps * UNIT_TO_M
    groups = {}
    for lo, hi, name in SPEED_BINS:
        pick = (speed >= lo) & (speed < hi)
        if pick.any():
            groups[name] = windows[torch.as_tensor(pick)]
    return groups


def is_locomotion(content: str) -> bool:
    """Walks (straight, turning, sideways) and runs: the issue's "locomotion"."""
    return content.startswith(("walk", "run"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="datasets/bandai15")
    ap.add_argument("--split", default="test")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped model")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--by", choices=("content", "speed"), default="content", help="how to group the windows")
    ap.add_argument("--no-plant-feet", dest="plant_feet", action="store_false",
                    help="score the samples without the sampler's foot planting (sampling/plant.py)")
    ap.add_argument("--noise-scale", type=float, default=SampleConfig.noise_scale, help="sampling temperature")
    args = ap.parse_args()
    model, ds = load_model(args.checkpoint), load_dataset(args.data)
    groups = windows_by_content(ds, args.split) if args.by == "content" else windows_by_speed(ds, args.split)
    stats = position_stats(ds, "train", CONTEXT - 1, 256)
    total = sum(len(v) for v in groups.values())
    print(f"{args.split}: {total} windows\n| {args.by} | windows | L2P model / interpolation 5 / 15 / 30 | "
          "interpolation L2P 5 / 15 / 30 | joint error (cm) model vs interpolation 15 / 30 |\n|---|---|---|---|---|")
    summed = {T: [0.0, 0.0] for T in TRANSITIONS}
    moving = {T: [0.0, 0.0] for T in TRANSITIONS}  # the locomotion contents (walks, turns, run) together
    for name in sorted(groups, key=lambda k: -len(groups[k])) if args.by == "content" else groups:
        cfg = SampleConfig(noise_scale=args.noise_scale, plant_feet=args.plant_feet)
        b = inbetweening_benchmark(model, ds, groups[name], stats, config=cfg,
                                   generator=torch.Generator().manual_seed(args.seed))["inbetweening"]
        m = [b["model"][str(T)]["l2p"] for T in TRANSITIONS]
        i = [b["interpolation"][str(T)]["l2p"] for T in TRANSITIONS]
        cm = " / ".join(f"{b['model'][str(T)]['mpe']:.1f} vs {b['interpolation'][str(T)]['mpe']:.1f}"
                        for T in TRANSITIONS[1:])
        for T, a, c in zip(TRANSITIONS, m, i):
            for total_of in (summed, moving) if args.by == "content" and is_locomotion(name) else (summed,):
                total_of[T][0] += a * len(groups[name])
                total_of[T][1] += c * len(groups[name])
        print(f"| {name} | {len(groups[name])} ({100 * len(groups[name]) / total:.0f}%) | "
              + " / ".join(f"{a / c:.2f}" for a, c in zip(m, i)) + " | " + " / ".join(f"{c:.2f}" for c in i)
              + f" | {cm} |", flush=True)
    n_moving = sum(len(v) for k, v in groups.items() if is_locomotion(k)) if args.by == "content" else 0
    if n_moving:
        print(f"| locomotion: {', '.join(sorted(k for k in groups if is_locomotion(k)))} (window-weighted) | "
              f"{n_moving} | " + " / ".join(f"{moving[T][0] / moving[T][1]:.3f}" for T in TRANSITIONS) + " | |")
    print("| all (window-weighted) | " + f"{total} | " + " / ".join(f"{summed[T][0] / summed[T][1]:.3f}"
                                                              for T in TRANSITIONS) + " | |")


if __name__ == "__main__":
    main()
