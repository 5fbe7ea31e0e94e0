"""Score checkpoints on the validation benchmark that chooses ``best/`` (``evaluation.evaluate.validation_benchmark``:
one sample per window at the default sampler, through the call ``kinetween inbetween`` makes): L2P and the mean joint
position error (cm, every axis alike: what a user measures) over interpolation's at 5 / 15 / 30 frames, the velocity
pops over real motion's and the score. Choose settings with it on ``--split val``, never on the test split.

    python benchmarks/score_checkpoints.py CK [CK ...] [--data datasets/bandai15] [--split val] [--windows 128]
        [--noise-scales 1 0.8 ...] [--seed 0]

``--noise-scales`` scores each checkpoint at each sampling temperature (``SampleConfig.noise_scale``); ``--seed``
draws other noise and other random key poses (the same for every checkpoint), to see how much of a difference
between checkpoints is the draw.

``shipped`` names the shipped model.
"""

from __future__ import annotations

import argparse

from kinetween.api import load_model
from kinetween.data.dataset import load_dataset
from kinetween.evaluation.evaluate import TRANSITIONS, validation_benchmark
from kinetween.sampling.inbetween import SampleConfig


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--data", default="datasets/bandai15")
    ap.add_argument("--split", default="val")
    ap.add_argument("--windows", type=int, default=128)
    ap.add_argument("--noise-scales", type=float, nargs="+", default=[SampleConfig.noise_scale])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-plant-feet", dest="plant_feet", action="store_false",
                    help="score the samples without the sampler's foot planting (sampling/plant.py)")
    ap.add_argument("--no-smooth-keys", dest="smooth_keys", action="store_false",
                    help="score the samples without the smoothing through the key poses (sampling/smooth_keys.py)")
    args = ap.parse_args()
    ds = load_dataset(args.data)
    Ts = " / ".join(map(str, TRANSITIONS))
    print(f"| checkpoint | L2P / interp. {Ts} | position error (cm) / interp. {Ts} | pop / real (context) | "
          "pop / real (10 random keys) | score |\n|---|---|---|---|---|---|")
    for ck in args.checkpoints:
        model = load_model(None if ck == "shipped" else ck)
        for scale in args.noise_scales:
            v = validation_benchmark(model, ds, split=args.split, windows=args.windows, seed=args.seed,
                                     config=SampleConfig(noise_scale=scale, plant_feet=args.plant_feet,
                                                                       smooth_keys=args.smooth_keys))
            name = ck if args.noise_scales == [SampleConfig.noise_scale] else f"{ck}, noise scale {scale:g}"
            print(f"| {name} | " + " / ".join(f"{v[f'ratio_{T}']:.3f}" for T in TRANSITIONS) + " | "
                  + " / ".join(f"{v[f'mpe_ratio_{T}']:.3f}" for T in TRANSITIONS)
                  + f" | {v['pop']:.2f} | {v['pop_keys']:.2f} | {v['score']:.4f} |", flush=True)


if __name__ == "__main__":
    main()
