"""Planted feet, by content: how fast the toes slide while they are near the ground, in the model's in-betweens, in
interpolation's and in the real motion, on the LaFAN1 windows of a split (10 context frames, a gap of 15 or 30, the
target; one sample at the default sampler, through the path ``kinetween inbetween`` takes; no ``--fix-feet``).

A toe is near the ground in a frame when it is within 2 cm of the lowest toe height of that window's real motion;
its speed there is its ground-plane speed (m/s) between that frame and the next, over the gap's frames. Real motion
is scored on its own near-ground frames, so "x real" is the slide a method adds.

    python benchmarks/foot_contact.py [--data datasets/bandai15_all] [--split test] [--checkpoint CK]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from l2p_by_content import windows_by_content

from kinetween.api import load_model
from kinetween.data.features import body_subtree, features_to_positions
from kinetween.evaluation.benchmark import CONTEXT, generate_windows, lafan_inputs
from kinetween.sampling.baselines import interpolation
from kinetween.sampling.inbetween import SampleConfig

GAPS = (15, 30)
NEAR_CM = 2.0  # (5 cm takes in the toes rolling off and landing, where real toes move at 0.6 m/s in a walk)


def toe_speeds(pos_cm: torch.Tensor, floor_cm: torch.Tensor, toes: list[int], gap: slice, fps: float) -> np.ndarray:
    """Ground speeds (m/s) of the toes in the frames of ``gap`` where they are within NEAR_CM of ``floor_cm`` (N,)."""
    p = pos_cm[:, :, toes]  # (N, T, 2, 3)
    step = (p[:, 1:, :, [0, 2]] - p[:, :-1, :, [0, 2]]).norm(dim=-1) * fps / 100.0  # (N, T - 1, 2)
    near = p[:, :-1, :, 1] <= floor_cm[:, None, None] + NEAR_CM
    sel = torch.zeros_like(near)
    sel[:, gap] = True
    return step[near & sel].numpy()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="datasets/bandai15_all")
    ap.add_argument("--split", default="test")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped model")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-plant-feet", dest="plant_feet", action="store_false",
                    help="score the samples without the sampler's foot planting (sampling/plant.py)")
    args = ap.parse_args()
    from kinetween.data.dataset import load_dataset

    model, ds = load_model(args.checkpoint), load_dataset(args.data)
    lay, parents = ds.layout, ds.skeleton.parents
    sub = list(body_subtree(parents, lay.trajectory_joint))  # the joints features_to_positions gives, in order
    toes = [sub.index(ds.skeleton.index(n)) for n in ("Toes_L", "Toes_R")]
    cfg = SampleConfig(plant_feet=args.plant_feet)
    groups = windows_by_content(ds, args.split)
    print(f"{args.split}: toe ground speed (m/s) near the ground over the gap, mean over near-ground frames\n"
          "| content | windows | gap | real | model (x real) | interpolation (x real) |\n|---|---|---|---|---|---|")
    totals = {g: {k: [] for k in ("real", "model", "interpolation")} for g in GAPS}
    for name in sorted(groups, key=lambda k: -len(groups[k])):
        windows = groups[name]
        for T in GAPS:
            L = CONTEXT + T + 1
            W = max(L, model.window)
            known, kmask, pad = lafan_inputs(windows, T, W)
            kmask, pad = kmask.expand(len(windows), W), pad.expand(len(windows), W)
            gen = torch.Generator().manual_seed(args.seed)
            outs = {"real": known,
                    "model": generate_windows(model, "model", known, kmask, pad, cfg, gen),
                    "interpolation": generate_windows(None, interpolation, known, kmask, pad, cfg, gen)}
            real_pos = features_to_positions(known[:, :L].double(), lay, parents)
            floor = real_pos[:, :, toes, 1].amin(dim=(1, 2))
            gap = slice(CONTEXT - 1, L - 1)  # the steps into, through and out of the gap
            speeds = {k: toe_speeds(features_to_positions(v[:, :L].double(), lay, parents), floor, toes, gap, ds.fps)
                      for k, v in outs.items()}
            for k, v in speeds.items():
                totals[T][k].append(v)
            real = speeds["real"].mean() if len(speeds["real"]) else float("nan")
            cells = [f"{speeds[k].mean():.3f} ({speeds[k].mean() / real:.2f}x)" if len(speeds[k]) else "-"
                     for k in ("model", "interpolation")]
            print(f"| {name} | {len(windows)} | {T} | {real:.3f} | {cells[0]} | {cells[1]} |", flush=True)
    for T in GAPS:
        m = {k: np.concatenate(v).mean() for k, v in totals[T].items()}
        print(f"| all | {sum(len(v) for v in groups.values())} | {T} | {m['real']:.3f} | {m['model']:.3f} "
              f"({m['model'] / m['real']:.2f}x) | {m['interpolation']:.3f} ({m['interpolation'] / m['real']:.2f}x) |")


if __name__ == "__main__":
    main()
