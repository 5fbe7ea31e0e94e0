"""The named presets: ``paper`` (every choice the paper makes), ``small`` (CPU) and ``tiny`` (tests and CI), each a
whole run config, the model presets they are built from, and the training recipe the small ones share."""

from __future__ import annotations

from kinetween.config.diffusion import DiffusionConfig
from kinetween.config.model import ModelConfig
from kinetween.config.run import Config
from kinetween.config.train import LossWeights, TrainConfig
from kinetween.errors import ConfigError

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
