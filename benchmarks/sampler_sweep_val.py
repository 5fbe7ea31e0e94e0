"""The README's "Sampling steps" table: the shipped model's validation benchmark (``validation_benchmark``: one
sample per window, L2P over interpolation's at 5 / 15 / 30 frames, pop over real motion's at the LaFAN1 context
frame and at 10 random key poses) for a few samplers and step counts.

    python benchmarks/sampler_sweep_val.py [--data datasets/bandai15] [--checkpoint CK]
"""

from __future__ import annotations

import argparse

from kinetween.api import load_model
from kinetween.data.dataset import load_dataset
from kinetween.evaluation.evaluate import validation_benchmark
from kinetween.sampling.inbetween import SampleConfig

SETTINGS = [("ddim", 3), ("ddim", 5), ("ddim", 10), ("ddim", 20), ("ddpm", 5), ("dpmsolver", 5)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="datasets/bandai15")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped model")
    args = ap.parse_args()
    model, ds = load_model(args.checkpoint), load_dataset(args.data)
    print("| sampler | L2P ratio 5 / 15 / 30 | pop / real, context | pop / real, random keys |\n|---|---|---|---|")
    for sampler, steps in SETTINGS:
        r = validation_benchmark(model, ds, windows=256, config=SampleConfig(sampler=sampler, num_inference_steps=steps))
        print(f"| {sampler} {steps} | {r['ratio_5']:.3f} / {r['ratio_15']:.3f} / {r['ratio_30']:.3f} | {r['pop']:.2f} | "
              f"{r['pop_keys']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
