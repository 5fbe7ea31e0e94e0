"""The forward (noising) process: β schedules and the quantities every sampler reads.

One `NoiseSchedule` is built by `make_schedule(cfg)` and shared by training (`add_noise`, `sample_timesteps`) and
sampling (`kinetween.diffusion.samplers`), so the two can never disagree about ᾱ.

Timesteps are 0-based, as in diffusers: t ∈ {0, …, T−1}; index t holds the values after t+1 noising steps, so
``alpha_bar[0] = 1 − β_0`` and "step −1" is the clean data (ᾱ = 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from kinetween.config import BETA_SCHEDULES, DiffusionConfig  # noqa: F401
from kinetween.errors import ConfigError

def _cosine_betas(num_steps: int, max_beta: float = 0.999) -> np.ndarray:
    """Nichol & Dhariwal eq. 17: ᾱ(t) = cos²((t/T + s)/(1 + s) · π/2), s = 0.008; β capped at 0.999.

    Same discretisation as diffusers' ``squaredcos_cap_v2``, in float64.
    """

    def f(u: float) -> float:
        return math.cos((u + 0.008) / 1.008 * math.pi / 2) ** 2

    return np.array(
        [min(1.0 - f((i + 1) / num_steps) / f(i / num_steps), max_beta) for i in range(num_steps)],
        dtype=np.float64,
    )


def make_betas(cfg: DiffusionConfig) -> np.ndarray:
    """β_t for t = 0…T−1, float64, (T,)."""
    n = cfg.num_steps
    if cfg.beta_schedule == "cosine":
        return _cosine_betas(n)
    start, end = cfg.scaled_beta_range()
    if cfg.beta_schedule == "linear":
        return np.linspace(start, end, n, dtype=np.float64)
    # sigmoid, exactly as diffusers' DDPMScheduler: sigmoid(linspace(-6, 6, T)) · (β_end − β_start) + β_start
    s = 1.0 / (1.0 + np.exp(-np.linspace(-6.0, 6.0, n, dtype=np.float64)))
    return s * (end - start) + start


@dataclass(frozen=True, eq=False)
class NoiseSchedule:
    """Per-timestep tensors, each (T,) float32 (computed in float64).

    betas              β_t
    alphas             α_t = 1 − β_t
    alpha_bar          ᾱ_t = ∏_{s≤t} α_s
    alpha_bar_prev     ᾱ_{t−1}, with ᾱ_{−1} = 1
    posterior_variance β̃_t = β_t (1 − ᾱ_{t−1}) / (1 − ᾱ_t)   (Ho et al. 2020, eq. 7); β̃_0 = 0
    """

    config: DiffusionConfig
    betas: torch.Tensor
    alphas: torch.Tensor
    alpha_bar: torch.Tensor
    alpha_bar_prev: torch.Tensor
    posterior_variance: torch.Tensor
    sqrt_alpha_bar: torch.Tensor
    sqrt_one_minus_alpha_bar: torch.Tensor

    @property
    def num_steps(self) -> int:
        """T, the number of training timesteps."""
        return self.config.num_steps

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor | int) -> torch.Tensor:
        """x_t = √ᾱ_t x0 + √(1−ᾱ_t) ε. x0, noise (B, ...); t (B,) per-sample steps, or an int for all.

        Returns a new tensor (B, ...) of x0's dtype; inputs are not modified.
        """
        if x0.shape != noise.shape:
            raise ValueError(f"add_noise: x0 {tuple(x0.shape)} and noise {tuple(noise.shape)} differ in shape")
        t = torch.as_tensor(t, dtype=torch.long, device=self.alpha_bar.device)
        if t.ndim == 1 and t.shape[0] != x0.shape[0]:
            raise ValueError(f"add_noise: t has {t.shape[0]} steps for a batch of {x0.shape[0]}")
        if t.ndim > 1:
            raise ValueError(f"add_noise: t must be an int or (B,), got shape {tuple(t.shape)}")
        view = (-1,) + (1,) * (x0.ndim - 1) if t.ndim == 1 else ()
        a = self.sqrt_alpha_bar[t].reshape(view).to(device=x0.device, dtype=x0.dtype)  # (B, 1, …, 1)
        s = self.sqrt_one_minus_alpha_bar[t].reshape(view).to(device=x0.device, dtype=x0.dtype)
        return a * x0 + s * noise

    def sample_timesteps(
        self, batch: int, generator: torch.Generator | None = None, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """(B,) int64 timesteps drawn uniformly from {0, …, T−1}, on ``device`` (default: the generator's)."""
        if device is None:
            device = generator.device if generator is not None else "cpu"
        return torch.randint(0, self.num_steps, (batch,), generator=generator, device=device)

    def to(self, device: torch.device | str) -> NoiseSchedule:
        """A copy with every tensor on ``device``."""
        tensors = {k: v.to(device) for k, v in self.__dict__.items() if isinstance(v, torch.Tensor)}
        return NoiseSchedule(config=self.config, **tensors)


def make_schedule(cfg: DiffusionConfig | None = None) -> NoiseSchedule:
    """Build the `NoiseSchedule` for ``cfg`` (default: the paper's). Raises ConfigError for bad settings."""
    cfg = DiffusionConfig() if cfg is None else cfg
    if not isinstance(cfg, DiffusionConfig):
        raise ConfigError(f"diffusion: expected a DiffusionConfig, got {type(cfg).__name__}")
    betas = make_betas(cfg)
    alphas = 1.0 - betas
    alpha_bar = np.cumprod(alphas)
    alpha_bar_prev = np.concatenate([[1.0], alpha_bar[:-1]])
    posterior_variance = betas * (1.0 - alpha_bar_prev) / (1.0 - alpha_bar)

    def f32(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a)).to(torch.float32)

    return NoiseSchedule(
        config=cfg,
        betas=f32(betas),
        alphas=f32(alphas),
        alpha_bar=f32(alpha_bar),
        alpha_bar_prev=f32(alpha_bar_prev),
        posterior_variance=f32(posterior_variance),
        sqrt_alpha_bar=f32(np.sqrt(alpha_bar)),
        sqrt_one_minus_alpha_bar=f32(np.sqrt(1.0 - alpha_bar)),
    )
