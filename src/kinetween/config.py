"""Run configuration: frozen dataclasses, named presets, and ``--set section.key=value`` overrides.

The resolved config is written beside every checkpoint as JSON, so a checkpoint describes itself.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

from kinetween.diffusion.schedule import DiffusionConfig
from kinetween.errors import ConfigError
from kinetween.model.denoiser import MODEL_PRESETS, ModelConfig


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
    bf16: bool = False  # autocast to bfloat16 (CPU or GPU)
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
    # Share of windows whose arms (both sided chains above the hips, data/dataset.arm_columns) move as another
    # window's of the same batch does, frame for frame: gestures over other legs and root paths; 0 = off (the paper).
    arm_mix_prob: float = 0.0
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
    scale_batches: int = 16  # batches of 64 training windows the residual's std is fitted on (training/loop.fit_scale)
    # best/ is the checkpoint with the lowest validation "loss" (the mixture's five terms), or the best
    # "benchmark" score: the mean LaFAN1 L2P ratio to interpolation at 5/15/30 frames on validation windows.
    select_on: str = "loss"
    val_windows: int = 64  # windows of the validation benchmark (select_on="benchmark")

    def __post_init__(self):
        """Every value checked when the config is made (a preset, ``--set``, a flag or a checkpoint's JSON), so a
        bad one is a ConfigError naming it rather than a crash, a silent no-op or a run that never ends."""
        import math

        from kinetween.diffusion.keyframes import KEYFRAME_PATTERNS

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
                                      ("balance_contents", 0.0, 1.0, False), ("arm_mix_prob", 0.0, 1.0, False)):
            v = getattr(self, name)
            if not is_num(v) or v < lo or v > hi or (lo_open and v <= lo):
                bad(name, f"a number {'above' if lo_open else 'from'} {lo:g} {'and up ' if lo_open else ''}to {hi:g}")
        if not is_num(self.time_warp) or not 1.0 <= self.time_warp <= 4.0:
            bad("time_warp", "a number from 1 (off) to 4")
        if not isinstance(self.bf16, bool) or not isinstance(self.random_yaw, bool) or \
                not isinstance(self.residual_scaling, bool):
            raise ConfigError("train.bf16, train.random_yaw and train.residual_scaling must be true or false")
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


@dataclass(frozen=True)
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


MIXTURE_USERS = {"random": 0.15, "transition": 0.55, "ends": 0.2, "sparse": 0.05, "single": 0.05}
MIXTURE_TASK = {"random": 0.25, "transition": 0.3, "ends": 0.25, "sparse": 0.1, "single": 0.1}
# The recipe of the Quality work (README "Training recipe"): loss on the task's frames, half the batches the
# benchmarked task, unit-std residual, key envelope, an acceleration term, best/ chosen on the validation benchmark
# (with the `small` model's hermite baseline).
TASK_TRAINING = dict(loss_frames="task", lafan_fraction=0.5, residual_scaling=True, select_on="benchmark",
                     keyframe_mixture=MIXTURE_TASK, losses=LossWeights(l_c=0.0, l_p_acc=10.0))

PRESETS: dict[str, Config] = {
    "paper": Config(MODEL_PRESETS["paper"], DiffusionConfig(), TrainConfig()),
    "small": Config(MODEL_PRESETS["small"], DiffusionConfig(),
                    TrainConfig(batch_size=64, lr=4e-4, warmup_steps=200, steps=6000, eval_every=250, ema_decay=0.998,
                                **TASK_TRAINING)),
    "tiny": Config(MODEL_PRESETS["tiny"], DiffusionConfig(num_steps=50),
                   TrainConfig(batch_size=16, lr=1e-3, warmup_steps=10, steps=200, eval_every=50, eval_batches=2,
                               ema_decay=0.9, log_every=5, scale_batches=2,
                               **dict(TASK_TRAINING, select_on="loss"))),
}


def get_preset(name: str) -> Config:
    if name not in PRESETS:
        raise ConfigError(f"config: unknown preset {name!r}; expected one of {', '.join(PRESETS)}")
    return PRESETS[name]


def _convert(text: str, current, key: str):
    try:
        if isinstance(current, bool):
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
        if isinstance(current, dict):
            value = json.loads(text)
            if not isinstance(value, dict):
                raise ValueError
            return value
        return text
    except ValueError:
        kind = type(current).__name__
        raise ConfigError(f"override {key}={text}: expected a {kind}") from None


def apply_overrides(cfg: Config, overrides: list[str]) -> Config:
    """``["model.d_model=128", "train.losses.l_c=2"]`` -> a new Config; ConfigError names a bad key or value."""
    for item in overrides or []:
        key, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(f"override {item!r}: expected section.key=value")
        cfg = _replace_path(cfg, key.strip().split("."), text.strip(), key)
    return cfg


def _replace_path(obj, path, text, full_key):
    names = {f.name for f in dataclasses.fields(obj)}
    if path[0] not in names:
        raise ConfigError(f"override {full_key}: unknown key {path[0]!r}; expected one of {', '.join(sorted(names))}")
    current = getattr(obj, path[0])
    if len(path) == 1:
        if dataclasses.is_dataclass(current):
            raise ConfigError(f"override {full_key}: {path[0]!r} is a section; name a key inside it")
        value = _convert(text, current, full_key)
    else:
        if not dataclasses.is_dataclass(current):
            raise ConfigError(f"override {full_key}: {path[0]!r} has no keys")
        value = _replace_path(current, path[1:], text, full_key)
    return dataclasses.replace(obj, **{path[0]: value})


def config_to_json(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


def config_from_json(d: dict) -> Config:
    try:
        train = dict(d["train"])
        train["losses"] = LossWeights(**train.get("losses", {}))  # fields added since default to the old behaviour
        return Config(ModelConfig(**d["model"]), DiffusionConfig(**d["diffusion"]), TrainConfig(**train))
    except (KeyError, TypeError) as err:
        raise ConfigError(f"config: cannot read ({err})") from None
