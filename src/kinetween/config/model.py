"""The ``model`` section of the run config: ``ModelConfig``, the denoiser's architecture and what it is conditioned
on (parameterisation, baseline curve, key envelope)."""

from __future__ import annotations

from dataclasses import dataclass

from kinetween.errors import ConfigError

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
