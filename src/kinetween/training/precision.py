"""bf16 autocast or fp32 for training, chosen by measuring this machine (``train.bf16 = "auto"``).

bfloat16 matrix products are fast where the CPU has AMX or AVX-512 BF16 (or on a GPU) and several times slower
where it emulates them (this project's AVX2 machines: a train step 4-8x slower, README "Speed"), so neither is a
safe default. ``choose_bf16`` times the product that dominates a training step — a feed-forward block at the model's
width, forward and backward, on a batch of window frames — in both precisions and picks bf16 only when it is clearly
faster. The choice is written into the run's config, so a resumed run keeps it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

SPEEDUP_NEEDED = 1.15  # bf16 must be this much faster: a noisy tie keeps fp32's accuracy


@dataclass(frozen=True)
class PrecisionChoice:
    bf16: bool
    fp32_s: float  # seconds per timed block, median of the repeats
    bf16_s: float

    def __str__(self) -> str:
        ratio = self.fp32_s / self.bf16_s
        faster = f"{ratio:.2f}x as fast" if ratio >= 1 else f"{1 / ratio:.2f}x slower"
        return f"{'bf16 autocast' if self.bf16 else 'fp32'} (bf16 measured {faster} than fp32 on this machine)"


def _time_block(width: int, hidden: int, rows: int, device, bf16: bool, repeats: int) -> float:
    g = torch.Generator(device="cpu").manual_seed(0)
    x = torch.randn(rows, width, generator=g).to(device)
    w1 = torch.randn(width, hidden, generator=g).div_(width ** 0.5).to(device).requires_grad_()
    w2 = torch.randn(hidden, width, generator=g).div_(hidden ** 0.5).to(device).requires_grad_()

    def step():
        with torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=bf16):
            y = torch.relu(x @ w1) @ w2
        y.float().square().mean().backward()
        if torch.device(device).type == "cuda":
            torch.cuda.synchronize()

    step()  # warm-up: kernels chosen, memory allocated
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def choose_bf16(d_model: int, ff_dim: int, window: int, batch_size: int, device="cpu", *,
                repeats: int = 5, timer=_time_block) -> PrecisionChoice:
    """Time a (batch x window frames, d_model) -> ff_dim -> d_model block, forward and backward, in fp32 and under
    bf16 autocast on ``device`` and return which to train in (``timer`` is replaceable for tests)."""
    rows = max(1, min(batch_size, 16)) * window  # a few windows' frames: the measurement takes well under a second
    fp32 = timer(d_model, ff_dim, rows, device, False, repeats)
    bf16 = timer(d_model, ff_dim, rows, device, True, repeats)
    return PrecisionChoice(fp32 / bf16 >= SPEEDUP_NEEDED, fp32, bf16)
