"""The run config: ``Config``, the model, diffusion and train sections together, and its JSON form (written beside
every checkpoint, so a checkpoint describes itself)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from kinetween.config.diffusion import DiffusionConfig
from kinetween.config.model import ModelConfig
from kinetween.config.train import LossWeights, TrainConfig
from kinetween.errors import ConfigError


@dataclass(frozen=True)
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


def config_to_json(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


def config_from_json(d: dict) -> Config:
    try:
        train = dict(d["train"])
        train["losses"] = LossWeights(**train.get("losses", {}))  # fields added since default to the old behaviour
        return Config(ModelConfig(**d["model"]), DiffusionConfig(**d["diffusion"]), TrainConfig(**train))
    except (KeyError, TypeError) as err:
        raise ConfigError(f"config: cannot read ({err})", param="config") from None
