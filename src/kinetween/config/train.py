"""The ``train`` section of the run config: ``TrainConfig`` (optimiser, schedule, what the batches hold, which frames
the loss scores, how best/ is chosen), its loss weights (``LossWeights``) and the key-frame patterns training
draws."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from kinetween.errors import ConfigError

KEYFRAME_PATTERNS = ("random", "transition", "ends", "sparse", "single")  # drawn by diffusion/keyframes.py


@dataclass(frozen=True)
class LossWeights:
    """Weights of the paper's five loss terms and our acceleration term (``training/losses.py``)."""

    l_g: float = 1.0
    l_r: float = 1.0
    l_c: float = 1.0
    l_r_vel: float = 1.0
    l_p_vel: float = 1.0
    l_p_acc: float = 0.0  # not in the paper
    l_p_scored: float = 0.0  # not in the paper: positions z-scored per joint and axis as the benchmark's L2P
    l_foot: float = 0.0  # not in the paper: predicted slide of joints the real motion has planted (MDM's foot term)


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 20000
    batch_size: int = 128  # the paper's
    lr: float = 1e-4
    weight_decay: float = 0.01
    warmup_steps: int = 500
    min_lr_ratio: float = 0.05  # cosine decay ends at lr * this
    grad_clip: float = 1.0
    ema_decay: float = 0.999  # the EMA weights are the ones used for sampling
    # autocast to bfloat16: true, false, or "auto" = measured on the machine at the start of the run
    # (training/precision.py: bf16 only where it is clearly faster; the resolved choice is saved with the run)
    bf16: bool | str = "auto"
    seed: int = 0
    eval_every: int = 500  # validation loss every N steps
    eval_batches: int = 8
    checkpoint_minutes: float = 3.0  # save at least this often, so an interruption loses little
    log_every: int = 10
    num_threads: int = 0  # torch threads per process; 0 = torch's default
    # Key-frame patterns drawn during training (weights). The paper uses only "random".
    keyframe_mixture: dict = field(default_factory=lambda: {"random": 1.0})
    max_keyframes: int = 0  # 0 = window // 2 (the paper's L <= B/2)
    random_yaw: bool = True  # rotate each window about the vertical axis when drawn
    # Replay a share of the windows faster or slower (data/dataset.draw_batch): speeds log-uniform in
    # [1 / time_warp, time_warp] for a time_warp_prob share of windows; 1 = off (the paper).
    time_warp: float = 1.0
    time_warp_prob: float = 0.5
    mirror_prob: float = 0.0  # share of windows mirrored left to right (data/mirror.py); 0 = off (the paper)
    # Draw windows of rare contents more often: each weighs (its content's window count) ** -balance_contents
    # (data/dataset.content_balanced_weights); 0 = uniform over windows (the paper), 1 = every content alike.
    balance_contents: float = 0.0
    # Draw each training window with weight 1 / (its clip's frame phases): every second of motion counts alike,
    # whatever the clip's frame rate (a 120 fps clip at 15 fps gives 8 phase sequences, a 30 fps one 2). False:
    # windows uniformly, as stages 1-6 were trained (all their clips 30 fps).
    balance_phases: bool = False
    # Share of windows whose arms (both sided chains above the hips, data/dataset.arm_columns) move as another
    # window's of the same batch does, frame for frame: gestures over other legs and root paths; 0 = off (the paper).
    arm_mix_prob: float = 0.0
    # Std (degrees) of a constant random turn of each window's trunk, neck, head, collars and upper arms
    # (data/style_jitter.py): postures other actors and rigs hold; 0 = off (the paper).
    style_jitter_deg: float = 0.0
    losses: LossWeights = field(default_factory=LossWeights)
    # Which frames the loss scores: "all" non-padding frames (the paper) or "task" (training/losses.py).
    loss_frames: str = "all"
    extrapolation_weight: float = 0.1  # "task": weight of frames outside the keys, where extrapolating is the job
    # Share of batches that are the benchmarked task exactly (LaFAN1: 10 past frames, a gap of 1..lafan_max_gap,
    # one target; 10 + lafan_max_gap + 1 frames, so such a batch also costs less). 0 = the mixture only (paper).
    lafan_fraction: float = 0.0
    lafan_max_gap: int = 30
    # Residual models: scale the diffused residual to unit std per dimension (statistics saved in the checkpoint).
    residual_scaling: bool = False
    scale_batches: int = 16  # batches of 64 training windows the residual's std is fitted on (training/setup.fit_scale)
    # Fine-tuning (--init): keep the checkpoint's feature normaliser and residual scale instead of fitting both to
    # the new dataset, so the network's inputs and outputs keep their meaning (False: refit, as stages 1-6 did).
    keep_init_scales: bool = False
    # best/ is the checkpoint with the lowest validation "loss" (the mixture's five terms), or the best
    # "benchmark" score: the mean LaFAN1 L2P ratio to interpolation at 5/15/30 frames on validation windows.
    select_on: str = "loss"
    val_windows: int = 64  # windows of the validation benchmark (select_on="benchmark")

    def __post_init__(self):
        """Every value checked when the config is made (a preset, ``--set``, a flag or a checkpoint's JSON), so a
        bad one is a ConfigError naming it rather than a crash, a silent no-op or a run that never ends."""

        def bad(name, want):
            raise ConfigError(f"train.{name}: must be {want}, got {getattr(self, name)!r}")

        def is_int(v):
            return isinstance(v, int) and not isinstance(v, bool)

        def is_num(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        for name, lo in (("steps", 1), ("batch_size", 1), ("warmup_steps", 0), ("eval_every", 1), ("eval_batches", 1),
                         ("log_every", 1), ("num_threads", 0), ("max_keyframes", 0), ("lafan_max_gap", 1),
                         ("val_windows", 1), ("seed", 0), ("scale_batches", 1)):
            v = getattr(self, name)
            if not is_int(v) or v < lo or v > 2**63 - 1:
                bad(name, f"an integer >= {lo}")
        for name, lo, hi, lo_open in (("lr", 0.0, 10.0, True), ("weight_decay", 0.0, 1e3, False),
                                      ("min_lr_ratio", 0.0, 1.0, False), ("grad_clip", 0.0, 1e9, True),
                                      ("ema_decay", 0.0, 1.0, False), ("checkpoint_minutes", 0.0, 1e6, False),
                                      ("extrapolation_weight", 0.0, 1e6, False), ("lafan_fraction", 0.0, 1.0, False),
                                      ("time_warp_prob", 0.0, 1.0, False), ("mirror_prob", 0.0, 1.0, False),
                                      ("balance_contents", 0.0, 1.0, False), ("arm_mix_prob", 0.0, 1.0, False),
                                      ("style_jitter_deg", 0.0, 45.0, False)):
            v = getattr(self, name)
            if not is_num(v) or v < lo or v > hi or (lo_open and v <= lo):
                bad(name, f"a number {'above' if lo_open else 'from'} {lo:g} {'and up ' if lo_open else ''}to {hi:g}")
        if not is_num(self.time_warp) or not 1.0 <= self.time_warp <= 4.0:
            bad("time_warp", "a number from 1 (off) to 4")
        if not (isinstance(self.bf16, bool) or self.bf16 == "auto"):
            raise ConfigError(f"train.bf16: expected true, false or auto, got {self.bf16!r}", param="train.bf16")
        if not isinstance(self.random_yaw, bool) or not isinstance(self.residual_scaling, bool):
            raise ConfigError("train.random_yaw and train.residual_scaling must be true or false")
        mix = self.keyframe_mixture
        if not isinstance(mix, dict) or not mix or any(k not in KEYFRAME_PATTERNS for k in mix) or \
                not all(is_num(w) and w >= 0 for w in mix.values()) or not sum(mix.values()) > 0:
            bad("keyframe_mixture", f"weights >= 0 (not all 0) of {', '.join(KEYFRAME_PATTERNS)}")
        if self.loss_frames not in ("all", "task"):
            bad("loss_frames", "'all' or 'task'")
        if self.select_on not in ("loss", "benchmark"):
            bad("select_on", "'loss' or 'benchmark'")
        if not isinstance(self.losses, LossWeights) or not all(
                is_num(getattr(self.losses, f.name)) and getattr(self.losses, f.name) >= 0
                for f in dataclasses.fields(LossWeights)):
            raise ConfigError(f"train.losses: weights must be numbers >= 0, got {self.losses!r}")
