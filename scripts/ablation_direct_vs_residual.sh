#!/bin/bash
# Ablation, small budget: the paper's direct parameterisation vs residual (d128, 2+2 layers, 300 steps, batch 32).
cd /work/main
for p in residual direct; do
  base="model.context_baseline=true"; [ "$p" = direct ] && base="model.context_baseline=false"
  .venv/bin/kinetween train --data datasets/bandai15 --out runs/ablation/$p --config small \
    --set model.parameterization=$p --set $base --set model.d_model=128 --set model.ff_dim=512 \
    --set model.context_layers=2 --set model.denoiser_layers=2 --set train.eval_every=100 --set train.warmup_steps=50 \
    --steps 300 --batch-size 32 > runs/ablation/$p.log 2>&1
  .venv/bin/python benchmarks/val_transitions.py runs/ablation/$p/last 10 pad > runs/ablation/$p.val.txt 2>&1
done
