#!/bin/bash
# Style jitter (train.style_jitter_deg) against a control: the shipped model fine-tuned 750 more steps on Bandai +
# the other rigs, one process each (both at once on the 2 cores), the same seed and recipe but the jitter.
cd "$(git rev-parse --show-toplevel)" && . .venv/bin/activate  # the repository root
common="--data datasets/bandai15_rigs --config small --init runs/rigs_big_best500 --steps 750 --set train.lr=1e-4 --set train.warmup_steps=50 --set train.eval_every=250 --set train.eval_batches=4 --set train.val_windows=128 --set train.num_threads=1 --set train.mirror_prob=0.5 --set train.losses.l_p_scored=1 --set train.losses.l_foot=10 --set train.keep_init_scales=true --set train.balance_phases=true"
OMP_NUM_THREADS=1 kinetween train --out runs/style10 $common --set train.style_jitter_deg=10 "$@" > runs/style10.out 2>&1 &
OMP_NUM_THREADS=1 kinetween train --out runs/style0 $common "$@" > runs/style0.out 2>&1 &
wait
date > runs/s37/style.done
