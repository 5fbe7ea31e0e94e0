"""The ``diffusion`` section of the run config: ``DiffusionConfig``, the forward process (number of steps, the β
schedule)."""

from __future__ import annotations

from dataclasses import dataclass

from kinetween.errors import ConfigError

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
