"""Reverse-process samplers for an x0-predicting denoiser, behind one diffusers-like interface.

Notation (variable name -> symbol):

| name            | symbol            | meaning                                                        |
|-----------------|-------------------|----------------------------------------------------------------|
| ``x_t``         | x_t               | the current noisy sample at timestep t (0-based, t ≤ T−1)      |
| ``x0_pred``     | x̂0 = f_θ(x_t, t)  | the model's prediction of the clean sample ('sample' type)     |
| ``prev_t``      | t'                | the next timestep in ``timesteps`` (t−1 with all T steps); −1 = clean |
| ``alpha_bar``   | ᾱ_t               | ∏_{s≤t} (1 − β_s); ᾱ_{−1} = 1                                   |
| ``beta``        | β_{t→t'}          | 1 − ᾱ_t/ᾱ_{t'}: the one-step β between the chosen steps (= β_t when t' = t−1) |
| ``var``         | β̃_{t→t'}          | β_{t→t'} (1 − ᾱ_{t'}) / (1 − ᾱ_t): posterior variance           |
| ``eps_pred``    | ε̂                 | (x_t − √ᾱ_t x̂0) / √(1 − ᾱ_t): the noise implied by x̂0          |
| ``noise``       | ε, z              | fresh standard normal noise                                    |
| ``eta``         | η                 | DDIM stochasticity (0 = deterministic)                         |

Every sampler has ``set_timesteps(num_inference_steps)``, ``timesteps`` (descending int64 tensor (N,)),
``num_inference_steps`` and ``step(x0_pred, t, x_t, generator=None, noise=None) -> StepOutput``. ``step`` takes one
scalar t for the whole batch (as diffusers does); only ``NoiseSchedule.add_noise`` takes per-sample t.
"""

from __future__ import annotations

import inspect
import math
import warnings
from typing import Callable, NamedTuple

import numpy as np
import torch

from kinetween.config import SAMPLER_NAMES
from kinetween.diffusion.schedule import NoiseSchedule
from kinetween.errors import ConfigError

SPACINGS = ("leading", "trailing")


class StepOutput(NamedTuple):
    prev_sample: torch.Tensor  # x_{t'}, same shape as x_t
    pred_original_sample: torch.Tensor  # x̂0 as used by the step


def check_num_inference_steps(n, num_train: int) -> int:
    """The one validator of a sampling step count: an integer in 1..T (T = the schedule's ``num_steps``)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= num_train:
        raise ConfigError(f"num_inference_steps: must be an integer in 1..{num_train} (the model's diffusion steps), "
                          f"got {n!r}", param="num_inference_steps")
    return int(n)


def make_timesteps(num_train: int, num_inference: int, spacing: str) -> np.ndarray:
    """(N,) descending int64 timesteps, as diffusers' ``timestep_spacing`` (Lin et al. 2023, table 2).

    "trailing" starts at T−1, so even a few steps begin from (nearly) pure noise; "leading" starts at
    (N−1)·(T//N), which for few steps never sees the noisiest inputs the model was trained on.
    """
    if spacing == "leading":
        return (np.arange(num_inference) * (num_train // num_inference))[::-1].astype(np.int64)
    if spacing == "trailing":
        return (np.round(num_train - np.arange(num_inference) * (num_train / num_inference)) - 1).astype(np.int64)
    raise ConfigError(f"timestep_spacing: unknown spacing {spacing!r}; choose one of {', '.join(SPACINGS)}")


def _randn(like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """Standard normal noise shaped like ``like``, drawn as diffusers' ``randn_tensor`` draws it."""
    device = like.device
    if generator is not None and generator.device.type != device.type:
        device = generator.device  # a CPU generator drives a GPU run reproducibly
    return torch.randn(like.shape, generator=generator, device=device, dtype=like.dtype).to(like.device)


class _StridedSampler:
    """Shared timestep bookkeeping for the samplers written here."""

    def __init__(self, schedule: NoiseSchedule, num_inference_steps: int | None = None, spacing: str = "trailing"):
        if spacing not in SPACINGS:
            raise ConfigError(f"timestep_spacing: unknown spacing {spacing!r}; choose one of {', '.join(SPACINGS)}")
        self.schedule = schedule
        self.spacing = spacing
        # log ᾱ_t in float64 from the betas: 1 − ᾱ and 1 − ᾱ_t/ᾱ_{t'} then come from expm1 without the float32
        # cancellation that costs diffusers ~1e-4 relative in β near t = 0
        self._log_alpha_bar = torch.cumsum(torch.log1p(-schedule.betas.double().cpu()), 0).tolist()
        self.set_timesteps(num_inference_steps or schedule.num_steps)

    def set_timesteps(self, num_inference_steps: int) -> None:
        """Choose N evenly spaced steps out of T (N = T gives every step T−1, …, 0)."""
        num_train = self.schedule.num_steps
        n = check_num_inference_steps(num_inference_steps, num_train)
        self.num_inference_steps = int(n)
        self.timesteps = torch.from_numpy(make_timesteps(num_train, int(n), self.spacing).copy())
        ts = self.timesteps.tolist()
        self._prev = dict(zip(ts, ts[1:] + [-1]))

    def prev_timestep(self, t: int) -> int:
        """t', the step after t in ``timesteps``; −1 after the last one."""
        try:
            return self._prev[int(t)]
        except KeyError:
            raise ValueError(f"timestep {int(t)} is not in this sampler's timesteps; call set_timesteps") from None

    def _coefficients(self, t: int) -> tuple[float, float, float, float, float]:
        """(ᾱ_t, ᾱ_{t'}, 1 − ᾱ_t, 1 − ᾱ_{t'}, β_{t→t'}) as float64 Python numbers."""
        t, prev = int(t), self.prev_timestep(t)
        log_t = self._log_alpha_bar[t]
        log_prev = self._log_alpha_bar[prev] if prev >= 0 else 0.0
        return (math.exp(log_t), math.exp(log_prev), -math.expm1(log_t), -math.expm1(log_prev),
                -math.expm1(log_t - log_prev))


class DDPMSampler(_StridedSampler):
    """Ancestral sampling from the DDPM posterior q(x_{t'} | x_t, x̂0) (Ho et al. 2020, eqs. 6–7).

    With all T steps this is diffusers' DDPMScheduler (variance 'fixed_small'); with fewer, the betas between the
    chosen steps are recomputed as β_{t→t'} = 1 − ᾱ_t/ᾱ_{t'}, as diffusers does.
    """

    def step(self, x0_pred, t, x_t, generator=None, noise=None) -> StepOutput:
        _, ab_prev, om_t, om_prev, beta = self._coefficients(t)
        # 1. posterior mean μ̃ (eq. 7): √ᾱ_{t'} β/(1−ᾱ_t) · x̂0 + √(1−β) (1−ᾱ_{t'})/(1−ᾱ_t) · x_t
        c0 = ab_prev**0.5 * beta / om_t
        ct = (1.0 - beta) ** 0.5 * om_prev / om_t
        mean = c0 * x0_pred + ct * x_t
        if self.prev_timestep(t) < 0:
            return StepOutput(mean, x0_pred)  # 2. the last step returns the mean (β̃ = 0 there)
        # 3. add posterior noise with variance β̃ (eq. 7), 'fixed_small'
        var = beta * om_prev / om_t
        noise = _randn(x_t, generator) if noise is None else noise
        return StepOutput(mean + var**0.5 * noise, x0_pred)


class PaperSampler(_StridedSampler):
    """The update of Adewole et al. 2024.

    ``renoise=False`` (default): eq. 4 as printed, x_{t'} = x̂0 + √β̃_{t→t'} ε. Note that this keeps nothing of x_t
    and adds only a tiny amount of noise, so x_{t'} is far less noisy than the level the model expects at t'.
    ``renoise=True``: what the paper's text describes, re-noising x̂0 to step t' with the forward process,
    x_{t'} = √ᾱ_{t'} x̂0 + √(1−ᾱ_{t'}) ε. Neither adds noise at the last step (the output is x̂0).
    """

    def __init__(self, schedule, num_inference_steps=None, spacing="trailing", renoise: bool = False):
        self.renoise = bool(renoise)
        super().__init__(schedule, num_inference_steps, spacing)

    def step(self, x0_pred, t, x_t, generator=None, noise=None) -> StepOutput:
        _, ab_prev, om_t, om_prev, beta = self._coefficients(t)
        if self.prev_timestep(t) < 0:
            return StepOutput(x0_pred.clone(), x0_pred)
        noise = _randn(x_t, generator) if noise is None else noise
        if self.renoise:
            # 1. forward process to t' (the paper's eq. 1 applied to x̂0)
            return StepOutput(ab_prev**0.5 * x0_pred + om_prev**0.5 * noise, x0_pred)
        # 2. eq. 4 as printed, with β̃ = β (1−ᾱ_{t'})/(1−ᾱ_t)
        var = beta * om_prev / om_t
        return StepOutput(x0_pred + var**0.5 * noise, x0_pred)


class DDIMSampler(_StridedSampler):
    """DDIM (Song et al. 2021, eqs. 12 and 16) on any N ≤ T evenly spaced steps; eta=0 is deterministic.

    Unlike diffusers' DDIMScheduler (which steps back by T//N), t' is always the next chosen timestep, so
    spacings where T/N is not an integer are handled correctly.
    """

    def __init__(self, schedule, num_inference_steps=None, spacing="trailing", eta: float = 0.0):
        if not eta >= 0.0:
            raise ConfigError(f"eta must be >= 0, got {eta!r}", param="eta")
        self.eta = float(eta)
        super().__init__(schedule, num_inference_steps, spacing)

    def step(self, x0_pred, t, x_t, generator=None, noise=None) -> StepOutput:
        ab_t, ab_prev, om_t, om_prev, beta = self._coefficients(t)
        # 1. the noise implied by x̂0 (eq. 12's ε_θ, inverted from x_t = √ᾱ_t x0 + √(1−ᾱ_t) ε)
        eps_pred = (x_t - ab_t**0.5 * x0_pred) / om_t**0.5
        # 2. σ_t(η) = η √((1−ᾱ_{t'})/(1−ᾱ_t)) √(1 − ᾱ_t/ᾱ_{t'})   (eq. 16)
        sigma = self.eta * (om_prev / om_t * beta) ** 0.5
        # 3. x_{t'} = √ᾱ_{t'} x̂0 + √(1−ᾱ_{t'}−σ²) ε̂ + σ z   (eq. 12)
        direction = max(om_prev - sigma**2, 0.0) ** 0.5
        prev = ab_prev**0.5 * x0_pred + direction * eps_pred
        if sigma > 0.0:
            noise = _randn(x_t, generator) if noise is None else noise
            prev = prev + sigma * noise
        return StepOutput(prev, x0_pred)


class DPMSolverSampler:
    """DPM-Solver++(2M) (Lu et al. 2022) via diffusers' DPMSolverMultistepScheduler, fed our betas.

    Stateful (multistep): call ``step`` once per entry of ``timesteps``, in order; ``set_timesteps`` restarts.
    Settings: trailing spacing (first step at T−1), ``lower_order_final`` and ``final_sigmas_type='zero'`` — the
    diffusers defaults recommended for < 15 steps; the last step lands exactly on x̂0. Deterministic (ODE).
    """

    def __init__(self, schedule: NoiseSchedule, num_inference_steps: int | None = None, solver_order: int = 2):
        from diffusers import DPMSolverMultistepScheduler  # lazy: importing diffusers costs ~1.5 s

        self.schedule = schedule
        self._scheduler = DPMSolverMultistepScheduler(
            num_train_timesteps=schedule.num_steps,
            trained_betas=schedule.betas.cpu().numpy(),  # our betas, so every schedule (sigmoid too) works
            solver_order=solver_order,
            prediction_type="sample",
            algorithm_type="dpmsolver++",
            thresholding=False,
            timestep_spacing="trailing",
            lower_order_final=True,
            final_sigmas_type="zero",
        )
        self.set_timesteps(num_inference_steps or min(schedule.num_steps, 20))

    def set_timesteps(self, num_inference_steps: int) -> None:
        """Choose N steps (trailing spacing) and reset the multistep history."""
        num_train = self.schedule.num_steps
        n = check_num_inference_steps(num_inference_steps, num_train)
        with warnings.catch_warnings():  # diffusers 0.43 trips a NumPy 2 copy= DeprecationWarning in here
            warnings.simplefilter("ignore", DeprecationWarning)
            self._scheduler.set_timesteps(int(n))
        self.num_inference_steps = int(n)
        self.timesteps = self._scheduler.timesteps.to(torch.long)
        self._next = 0

    def step(self, x0_pred, t, x_t, generator=None, noise=None) -> StepOutput:
        if self._next >= len(self.timesteps) or int(t) != int(self.timesteps[self._next]):
            want = int(self.timesteps[self._next]) if self._next < len(self.timesteps) else None
            raise ValueError(f"DPMSolverSampler.step is stateful: expected t={want}, got {int(t)}; "
                             "call set_timesteps to restart")
        self._next += 1
        out = self._scheduler.step(x0_pred, int(t), x_t, generator=generator)
        return StepOutput(out.prev_sample, x0_pred)


SAMPLERS = {"ddpm": DDPMSampler, "paper": PaperSampler, "ddim": DDIMSampler, "dpmsolver": DPMSolverSampler}
assert tuple(SAMPLERS) == SAMPLER_NAMES  # config.SAMPLER_NAMES names them without importing torch


def make_sampler(name: str, schedule: NoiseSchedule, **kwargs):
    """A sampler by name: "ddpm", "paper", "ddim" or "dpmsolver"; kwargs go to its constructor
    (``num_inference_steps``; ``spacing`` for ddpm/paper/ddim; ``eta`` for ddim; ``renoise`` for paper;
    ``solver_order`` for dpmsolver)."""
    try:
        cls = SAMPLERS[name]
    except KeyError:
        raise ConfigError(f"sampler: unknown sampler {name!r}; choose one of {', '.join(SAMPLERS)}", param="sampler") from None
    try:
        inspect.signature(cls).bind(schedule, **kwargs)
    except TypeError as err:
        raise ConfigError(f"sampler {name!r}: {err}", param="sampler") from None
    return cls(schedule, **kwargs)


def sample_loop(
    model_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    sampler,
    shape: tuple[int, ...],
    generator: torch.Generator | None = None,
    x_T: torch.Tensor | None = None,
    callback: Callable[[int, int, StepOutput], None] | None = None,
    impute: Callable[[torch.Tensor, int], torch.Tensor] | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Run the reverse process from x_T ~ N(0, I) of ``shape`` (B, ...) and return x0 (B, ...).

    ``model_fn(x_t, t_batch (B,) int64) -> x0_pred``. ``impute(x_t, t) -> x_t`` runs on x_t before each model
    call (e.g. to overwrite key poses with their noised values); it is not applied to the returned x0.
    ``callback(i, t, step_output)`` runs after each step. Noise comes from ``generator`` (x_T first, then one
    draw per stochastic step), so the same seed gives the same output. Runs under ``torch.no_grad()``.
    """
    sampler.set_timesteps(sampler.num_inference_steps)  # restart (multistep samplers keep history)
    with torch.no_grad():
        if x_T is None:
            if device is None:
                device = generator.device if generator is not None else "cpu"
            x = torch.randn(tuple(shape), generator=generator, device=device, dtype=torch.float32)
        else:
            if tuple(x_T.shape) != tuple(shape):
                raise ValueError(f"sample_loop: x_T has shape {tuple(x_T.shape)}, expected {tuple(shape)}")
            x = x_T.clone()
        for i, t in enumerate(sampler.timesteps.tolist()):
            if impute is not None:
                x = impute(x, t)
            t_batch = torch.full((x.shape[0],), t, dtype=torch.long, device=x.device)
            out = sampler.step(model_fn(x, t_batch), t, x, generator=generator)
            x = out.prev_sample
            if callback is not None:
                callback(i, t, out)
    return x
