"""Every default and limit of kinetween, without torch: the run configuration (frozen dataclasses, named presets,
``--set section.key=value`` overrides), the sampling defaults (``SampleConfig``), the stitching context, and the
limits on what one request makes. The CLI, the server, the demo and ``evaluate`` read them here; importing this
module (or ``kinetween``) does not import torch.

The resolved run config is written beside every checkpoint as JSON, so a checkpoint describes itself.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

from kinetween.errors import ConfigError

# --- limits on one request (files have their own, in fileio.py) -------------------------------------------------
MAX_OUTPUT_FRAMES = 10_000   # frames of one generated motion (in-betweening, at the model's rate)
MAX_SAMPLES = 100            # --samples
MAX_GENERATED_FRAMES = 50_000  # samples x output frames of one request (time: about a minute on a laptop CPU)
MAX_RENDER_FRAMES = 3_000    # frames of a GIF / MP4 preview (each ~0.3 MB of pixels while encoding)
MAX_STEPS = 10_000           # sampling steps of one request
MAX_SEED = 2**63 - 1
MAX_JOBS = 1000              # jobs of one `kinetween inbetween --jobs` list
MAX_CONTEXT = 1000           # --context of stitch

# --- sampling and stitching ------------------------------------------------------------------------------------
SAMPLER_NAMES = ("ddpm", "paper", "ddim", "dpmsolver")  # diffusion/samplers.py SAMPLERS, in this order
METHODS = ("model", "interpolation", "zero-velocity")  # in-betweening: the model or a baseline (sampling/baselines.py)
# --- training -------------------------------------------------------------------------------------------------
KEYFRAME_PATTERNS = ("random", "transition", "ends", "sparse", "single")  # drawn by diffusion/keyframes.py

STITCH_CONTEXT = 10  # key frames taken from each side of a stitched transition (model frames), as LaFAN1's 10


@dataclass(frozen=True)
class SampleConfig:
    """Every sampling default, in one place: the CLI, the server, ``evaluate``, the demo and the benchmarks read
    them here (the Blender add-on, which runs without kinetween, has the same defaults, pinned by its tests)."""

    # DDIM, 5 trailing steps, chosen on the validation split (benchmarks/steps_sweep.py, README "Sampling steps"):
    # as varied as DDIM 10 (Multimodality 0.48; few-step DDPM loses 20% of it), L2P within 1.5% of the best
    # few-step setting, the lowest FID of them, less seam jerk, half the time. On the test split: FID within 1%
    # of the 300-step DDPM sampler's and L2P 4-14% lower.
    sampler: str = "ddim"
    num_inference_steps: int | None = 5  # sampling steps; None = all T of the schedule (diffusion.num_steps)
    eta: float = 0.0  # stochasticity of the DDIM update (0 = deterministic); only DDIM has this knob
    # the starting noise x_T is drawn as N(0, noise_scale²): below 1 trades variety for closeness to the keys'
    # likeliest motion (a sampling temperature, not in the paper; 1 = the paper). 0.5, chosen on the validation split
    # (docs/sampling.md "Sampling temperature") as the lowest FID that keeps at least half of 1's Multimodality at
    # both 10 and 20 random keys: for stage 6 on all the data's validation split, Multimodality 6.32 / 4.57 against
    # 1's 9.70 / 7.80 (0.4, the earlier default: 5.35 / 3.77, under half at 20 keys), FID 1574 / 1220 against
    # 2134 / 1516, L2P within 0.5% of 0.4's.
    noise_scale: float = 0.5
    impute: bool = False  # also impose the (noised) key poses on x_t at every step
    blend_frames: int = 0  # spread the final key-pose correction over this many neighbours (the key envelope
    # makes the correction vanish at key poses by construction, so no blend is needed: README "Key poses")
    overlap: int = 15  # frames shared by consecutive windows of a long output
    # hold still the feet the sample plants (sampling/plant.py): only leg rotations of generated frames change
    plant_feet: bool = True
    bf16: bool = False

    def __post_init__(self):
        if self.sampler not in SAMPLER_NAMES:
            raise ConfigError(f"sampler: unknown sampler {self.sampler!r}; choose one of {', '.join(SAMPLER_NAMES)}", param="sampler")
        if self.num_inference_steps is not None and self.num_inference_steps < 1:
            raise ConfigError(f"num_inference_steps: must be >= 1 (or None for all), got {self.num_inference_steps}", param="num_inference_steps")
        if not 0.0 <= self.eta <= 1.0:
            raise ConfigError(f"eta: must be in [0, 1], got {self.eta}", param="eta")
        if not 0.0 <= self.noise_scale <= 2.0:
            raise ConfigError(f"noise_scale: must be in [0, 2], got {self.noise_scale}", param="noise_scale")
        if self.eta and self.sampler != "ddim":
            raise ConfigError(f"eta: {self.eta} has no meaning for the {self.sampler!r} sampler (only ddim has eta)", param="eta")
        if self.blend_frames < 0 or self.overlap < 0:
            raise ConfigError(f"blend_frames and overlap must be >= 0, got {self.blend_frames}, {self.overlap}", param="blend_frames")

    @classmethod
    def from_options(cls, *, sampler: str | None = None, num_inference_steps: int | None = None,
                     eta: float | None = None, noise_scale: float | None = None, blend_frames: int | None = None,
                     impute: bool = False, bf16: bool = False, plant_feet: bool | None = None) -> SampleConfig:
        """The config of a request as the CLI and the server take it: an option left None is the default, and
        ``num_inference_steps=0`` is all of the model's diffusion steps. Raises ConfigError naming the option."""
        d = cls()
        steps = num_inference_steps
        if steps is not None and not 0 <= steps <= MAX_STEPS:
            raise ConfigError(f"num_inference_steps: must be from 0 to {MAX_STEPS} (0 = all), got {steps}",
                              param="num_inference_steps")
        if blend_frames is not None and not 0 <= blend_frames <= MAX_OUTPUT_FRAMES:
            raise ConfigError(f"blend_frames: must be from 0 to {MAX_OUTPUT_FRAMES}, got {blend_frames}",
                              param="blend_frames")
        return cls(sampler=d.sampler if sampler is None else sampler,
                   num_inference_steps=d.num_inference_steps if steps is None else (steps or None),
                   eta=d.eta if eta is None else float(eta),
                   noise_scale=d.noise_scale if noise_scale is None else float(noise_scale),
                   blend_frames=d.blend_frames if blend_frames is None else blend_frames, impute=impute, bf16=bf16,
                   plant_feet=d.plant_feet if plant_feet is None else bool(plant_feet))


def check_seed(seed, what: str = "seed") -> int:
    """A seed every entry point accepts: an integer from 0 to MAX_SEED (ConfigError naming ``what``)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"{what}: must be an integer from 0 to {MAX_SEED}, got {seed}", param=what)
    return seed



PARAMETERIZATIONS = ("direct", "residual")


BASELINE_CURVES = ("linear", "hermite")
ENVELOPE_SHAPES = ("exp", "gauss")


@dataclass(frozen=True)
class ModelConfig:
    feature_dim: int = 0  # D; 0 = not yet known, filled from the dataset before building a model
    window: int = 75  # frames per sample (5 s at 15 fps in the paper); longer inputs still work (sinusoidal PE)
    d_model: int = 512
    ff_dim: int = 2048
    num_heads: int = 8
    context_layers: int = 6
    denoiser_layers: int = 6
    dropout: float = 0.1
    parameterization: str = "direct"  # "direct" (paper) or "residual" (diffuse the difference from interpolation)
    context_baseline: bool = False  # also feed the baseline to the context encoder (not in the paper)
    norm_first: bool = True  # pre-LN: trains stably without warm-up; the paper does not say which it used
    step_in_context: bool = True  # paper: the step enters stack 1 too; False makes the context cacheable per request
    # residual only: frames over which the correction fades in from each key frame, 1 - exp(-d / key_envelope);
    # 0 = off (the paper has no such factor). See diffusion/conditioning.py.
    key_envelope: float = 0.0
    # its shape: "exp" 1 - exp(-d / tau), or "gauss" 1 - exp(-(d / tau)²), whose slope is 0 at the key, so the
    # correction adds no velocity jump there to first order (not in the paper).
    key_envelope_shape: str = "exp"
    # residual / context_baseline: the curve the correction is added to. "linear" (LERP / SLERP, the field's
    # interpolation baseline) or "hermite" (Catmull-Rom curves, velocity continuous through every key pose; not in
    # the paper). See data/interpolation.py.
    baseline: str = "linear"

    def __post_init__(self):
        if self.parameterization not in PARAMETERIZATIONS:
            raise ConfigError(f"model.parameterization: expected one of {PARAMETERIZATIONS}, "
                              f"got {self.parameterization!r}")
        for name in ("window", "d_model", "ff_dim", "num_heads", "context_layers", "denoiser_layers"):
            if getattr(self, name) < 1:
                raise ConfigError(f"model.{name}: must be >= 1, got {getattr(self, name)}")
        if self.feature_dim < 0:
            raise ConfigError(f"model.feature_dim: must be >= 0, got {self.feature_dim}")
        if self.d_model % self.num_heads or self.d_model % 2:
            raise ConfigError(f"model.d_model: {self.d_model} must be even and divisible by "
                              f"model.num_heads={self.num_heads}")
        if self.baseline not in BASELINE_CURVES:
            raise ConfigError(f"model.baseline: expected one of {BASELINE_CURVES}, got {self.baseline!r}")
        if not self.key_envelope >= 0.0:
            raise ConfigError(f"model.key_envelope: must be >= 0, got {self.key_envelope}")
        if self.key_envelope_shape not in ENVELOPE_SHAPES:
            raise ConfigError(f"model.key_envelope_shape: expected one of {ENVELOPE_SHAPES}, "
                              f"got {self.key_envelope_shape!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"model.dropout: must be in [0, 1), got {self.dropout}")


MODEL_PRESETS: dict[str, ModelConfig] = {
    # every choice the paper states: 2 x 6 layers, d 512, ff 2048, 8 heads, dropout 0.1, x0 of the motion
    "paper": ModelConfig(),
    # CPU-sized; residual over interpolation learns far faster at small budgets (reference.md section 5)
    "small": ModelConfig(d_model=128, ff_dim=512, num_heads=4, context_layers=3, denoiser_layers=3,
                         dropout=0.1, parameterization="residual", context_baseline=True, key_envelope=2.0,
                         baseline="hermite"),
    "tiny": ModelConfig(d_model=32, ff_dim=64, num_heads=2, context_layers=1, denoiser_layers=1,
                        dropout=0.0, parameterization="residual", key_envelope=2.0),
}


BETA_SCHEDULES = ("linear", "cosine", "sigmoid")


@dataclass(frozen=True)
class DiffusionConfig:
    """Settings of the forward process. Defaults are the paper's (T = 300, linear β)."""

    num_steps: int = 300
    beta_schedule: str = "linear"  # "linear" (paper) | "cosine" (squaredcos_cap_v2) | "sigmoid" (GeoDiff)
    beta_start: float = 1e-4
    beta_end: float = 0.02
    # 1e-4…0.02 was tuned for T=1000; at T=300 it leaves ᾱ_T ≈ 0.05 (x_T not pure noise), so scale by 1000/T.
    scale_linear_to_steps: bool = True

    def __post_init__(self) -> None:
        n = self.num_steps
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f"diffusion.num_steps must be a positive integer, got {n!r}")
        if self.beta_schedule not in BETA_SCHEDULES:
            raise ConfigError(
                f"diffusion.beta_schedule: unknown schedule {self.beta_schedule!r}; "
                f"choose one of {', '.join(BETA_SCHEDULES)}"
            )
        if self.beta_schedule == "cosine":
            return  # beta_start / beta_end are unused
        if not 0.0 < self.beta_start < self.beta_end:
            raise ConfigError(
                f"diffusion.beta_start/beta_end must satisfy 0 < beta_start < beta_end, "
                f"got {self.beta_start!r}, {self.beta_end!r}"
            )
        start, end = self.scaled_beta_range()
        if end >= 1.0:
            why = f" (scaled by 1000/{n} = {1000 / n:g})" if self.scale_linear_to_steps else ""
            raise ConfigError(
                f"diffusion.beta_end: β_end = {end:g}{why} must be < 1; raise diffusion.num_steps, lower "
                f"diffusion.beta_end, set diffusion.scale_linear_to_steps=false or use beta_schedule='cosine'"
            )

    def scaled_beta_range(self) -> tuple[float, float]:
        """(β_start, β_end) after the optional 1000/T scaling (improved DDPM, Nichol & Dhariwal 2021)."""
        scale = 1000.0 / self.num_steps if self.scale_linear_to_steps else 1.0
        return self.beta_start * scale, self.beta_end * scale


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
                                      ("balance_contents", 0.0, 1.0, False), ("arm_mix_prob", 0.0, 1.0, False)):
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
                               ema_decay=0.9, log_every=5, scale_batches=2, bf16=False,
                               **dict(TASK_TRAINING, select_on="loss"))),
}


def get_preset(name: str) -> Config:
    if name not in PRESETS:
        raise ConfigError(f"config: unknown preset {name!r}; expected one of {', '.join(PRESETS)}", param="config")
    return PRESETS[name]


def _convert(text: str, current, key: str):
    try:
        if key.split(".")[-1] == "bf16" and text.lower() == "auto":
            return "auto"
        if isinstance(current, bool) or key.split(".")[-1] == "bf16":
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
        raise ConfigError(f"override {key}={text}: expected a {kind}", param="override") from None


def apply_overrides(cfg: Config, overrides: list[str]) -> Config:
    """``["model.d_model=128", "train.losses.l_c=2"]`` -> a new Config; ConfigError names a bad key or value."""
    for item in overrides or []:
        key, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(f"override {item!r}: expected section.key=value", param="override")
        cfg = _replace_path(cfg, key.strip().split("."), text.strip(), key)
    return cfg


def _replace_path(obj, path, text, full_key):
    names = {f.name for f in dataclasses.fields(obj)}
    if path[0] not in names:
        raise ConfigError(f"override {full_key}: unknown key {path[0]!r}; expected one of {', '.join(sorted(names))}", param="override")
    current = getattr(obj, path[0])
    if len(path) == 1:
        if dataclasses.is_dataclass(current):
            raise ConfigError(f"override {full_key}: {path[0]!r} is a section; name a key inside it", param="override")
        value = _convert(text, current, full_key)
    else:
        if not dataclasses.is_dataclass(current):
            raise ConfigError(f"override {full_key}: {path[0]!r} has no keys", param="override")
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
        raise ConfigError(f"config: cannot read ({err})", param="config") from None
