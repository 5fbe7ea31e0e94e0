"""Average the EMA weights of fine-tuned checkpoints (``training/soup.py``) and score the result on the validation
benchmark that chooses ``best/`` (the score is saved in the soup's ``info.best_val``, as a run's ``best/`` has it).

    python scripts/average_checkpoints.py runs/task5/best runs/task10_armmix/best --out runs/soup
        [--data datasets/bandai15] [--windows 128]
"""

from __future__ import annotations

import argparse

from kinetween.data.dataset import load_dataset
from kinetween.evaluation.evaluate import TRANSITIONS, validation_benchmark
from kinetween.training.soup import average_checkpoints


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--data", default="datasets/bandai15")
    ap.add_argument("--windows", type=int, default=128)
    args = ap.parse_args()
    ds = load_dataset(args.data)
    v = {}

    def score(model):
        v.update(validation_benchmark(model, ds, split="val", windows=args.windows))
        return v["score"]

    average_checkpoints(args.checkpoints, args.out, score=score)
    print(f"{args.out}: the mean of {len(args.checkpoints)} checkpoints; validation L2P / interp. "
          + " / ".join(f"{v[f'ratio_{T}']:.3f}" for T in TRANSITIONS)
          + f", pop / real {v['pop']:.2f} (context) {v['pop_keys']:.2f} (random keys), score {v['score']:.4f}")


if __name__ == "__main__":
    main()
