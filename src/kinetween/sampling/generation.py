"""The sampling core: windows of features in, generated windows out, in the frame they came in.

``generate`` canonicalises each row of known features at its first key frame (as in training), denoises it
(``_sample_canonical``; ``_sample_constrained`` when partial keys or a path fix some dims), smooths it through the
key poses (``sampling/smooth_keys.py``), plants the feet (``sampling/plant.py``) and brings it back;
``impose_keys`` (``blend_keyframes``) then puts the known frames back exactly. ``inbetween_windows`` is the two together: the path every in-between takes (``sampling/inbetween.py``
window by window, ``evaluate`` and the benchmarks), so what is scored is what users get.
"""

from __future__ import annotations

import numpy as np
import torch

from kinetween.config import METHODS, SampleConfig
from kinetween.data.features import from_frame, reference_frame, to_frame
from kinetween.diffusion.conditioning import (encode_context, known_target, make_condition, predict_target,
                                             target_from_x0, x0_from_target)
from kinetween.diffusion.samplers import make_sampler, sample_loop
from kinetween.errors import KeyframeError
from kinetween.sampling.baselines import BASELINES
from kinetween.sampling.constraints import FeatureConstraints, constrained_condition, impose_yaw, masked_interpolation
from kinetween.sampling.plant import plant_feet
from kinetween.sampling.smooth_keys import smooth_through_keys

assert METHODS == ("model", *BASELINES)  # config.METHODS names them without importing torch


def _start_noise(shape, cfg: SampleConfig, generator, device) -> torch.Tensor:
    """x_T: drawn as ``sample_loop`` draws it (same generator, same order), times ``cfg.noise_scale``."""
    x = torch.randn(tuple(shape), generator=generator, device=generator.device, dtype=torch.float32)
    return x.to(device) * cfg.noise_scale


def _sampler_for(model, cfg: SampleConfig):
    kwargs = {"num_inference_steps": cfg.num_inference_steps or model.schedule.num_steps}
    if cfg.sampler == "ddim":
        kwargs["eta"] = cfg.eta
    return make_sampler(cfg.sampler, model.schedule, **kwargs)


@torch.no_grad()
def _sample_canonical(model, canon: torch.Tensor, keyframe_mask: torch.Tensor, pad_mask, cfg: SampleConfig,
                      generator: torch.Generator, constraints: FeatureConstraints | None = None,
                      on_step=None) -> torch.Tensor:
    """Rows already canonical at their first key frame -> un-normalised canonical features (N, W, F).
    ``on_step()`` runs after every denoising step (``sampling/progress.py``; it may raise to stop)."""
    if constraints is not None and constraints.any():
        return _sample_constrained(model, canon, keyframe_mask, pad_mask, cfg, generator, constraints, on_step)
    N, W, F = canon.shape
    cond = make_condition(model.config.model, model.normalizer, canon, keyframe_mask, pad_mask, model.residual_scale)
    context = None
    if not model.config.model.step_in_context:
        context = encode_context(model.denoiser, cond)  # step-independent: once per request

    def model_fn(x_t, t):
        return predict_target(model.denoiser, cond, x_t, t, bf16=cfg.bf16, context=context)

    def impute(x_t, t):
        noise = torch.randn(x_t.shape, generator=generator, device=x_t.device)
        noised = model.schedule.add_noise(known_target(cond), noise, torch.full((N,), t, device=x_t.device))
        return torch.where(keyframe_mask[..., None], noised, x_t)

    z = sample_loop(model_fn, _sampler_for(model, cfg), (N, W, F), generator=generator,
                    x_T=_start_noise((N, W, F), cfg, generator, canon.device),
                    impute=impute if cfg.impute else None, device=canon.device, callback=_step_callback(on_step))
    return model.normalizer.denormalize(x0_from_target(cond, z))


@torch.no_grad()
def _sample_constrained(model, canon: torch.Tensor, keyframe_mask: torch.Tensor, pad_mask, cfg: SampleConfig,
                        generator: torch.Generator, constraints: FeatureConstraints, on_step=None) -> torch.Tensor:
    """``_sample_canonical`` with partial constraints (``sampling/constraints.py``): the baseline and envelope
    follow the known dims; at every step the known dims of x_t are replaced by their noised target and those of
    ẑ0 by the target itself (and a facing is imposed by turning the root), and once more on the result."""
    N, W, F = canon.shape
    dims = constraints.dims.expand(N, W, F)
    yaw = None if constraints.yaw is None else constraints.yaw.expand(N, W)
    cond = constrained_condition(model.config.model, model.normalizer, canon, keyframe_mask, dims, pad_mask,
                                 model.residual_scale)
    target = target_from_x0(cond, model.normalizer.normalize(canon))  # z of the known values (0 for the residual)
    whole_known = known_target(cond)
    rot_dims = torch.zeros(F, dtype=torch.bool, device=canon.device)
    rot_dims[3:9] = True
    layout, parents = model.layout, model.skeleton.parents
    context = None
    if not model.config.model.step_in_context:
        context = encode_context(model.denoiser, cond)

    def project(z0):
        z0 = torch.where(dims, target, z0)
        if yaw is not None and torch.isfinite(yaw).any():
            x0 = model.normalizer.denormalize(x0_from_target(cond, z0))
            turned = target_from_x0(cond, model.normalizer.normalize(impose_yaw(x0, yaw, layout, parents)))
            z0 = torch.where(torch.isfinite(yaw)[..., None] & rot_dims, turned, z0)
        return z0

    def model_fn(x_t, t):
        return project(predict_target(model.denoiser, cond, x_t, t, bf16=cfg.bf16, context=context))

    def impute(x_t, t):
        steps = torch.full((N,), t, device=x_t.device)
        if cfg.impute:
            noise = torch.randn(x_t.shape, generator=generator, device=x_t.device)
            x_t = torch.where(keyframe_mask[..., None], model.schedule.add_noise(whole_known, noise, steps), x_t)
        noise = torch.randn(x_t.shape, generator=generator, device=x_t.device)
        return torch.where(dims, model.schedule.add_noise(target, noise, steps), x_t)

    z = sample_loop(model_fn, _sampler_for(model, cfg), (N, W, F), generator=generator, impute=impute,
                    x_T=_start_noise((N, W, F), cfg, generator, canon.device), device=canon.device,
                    callback=_step_callback(on_step))
    return model.normalizer.denormalize(x0_from_target(cond, project(z)))


def _step_callback(on_step):
    return None if on_step is None else (lambda i, t, out: on_step())


@torch.no_grad()
def generate(model, known: torch.Tensor, keyframe_mask: torch.Tensor, pad_mask: torch.Tensor | None = None,
             config: SampleConfig = SampleConfig(), generator: torch.Generator | None = None,
             method="model", chunk: int = 64, constraints: FeatureConstraints | None = None,
             on_step=None) -> torch.Tensor:
    """known (N, W, F) un-normalised features (read at key frames only), keyframe_mask (N, W) or (W,), pad_mask
    likewise (True = padding) -> (N, W, F) in the same frame as ``known``, before any final overwrite of the keys.

    Each row is canonicalised at its first key frame, as in training, generated and brought back.
    ``constraints``: dims of other frames whose ``known`` value is imposed, and facings (``sampling/constraints``);
    the interpolation baseline then interpolates each dim through the frames where it is known. ``method``: "model",
    a baseline's name (``sampling.baselines``) or a baseline ``fn(known, keyframe_mask) -> features``.
    ``on_step()``: called after each denoising step of each batch of ``chunk`` rows (it may raise to stop)."""
    N, W, F = known.shape
    mask = keyframe_mask.expand(N, W)
    if constraints is not None and not constraints.any():
        constraints = None
    if constraints is not None:
        constraints = FeatureConstraints(constraints.dims.expand(N, W, F),
                                         None if constraints.yaw is None else constraints.yaw.expand(N, W))
    if method == "interpolation" and constraints is not None:
        return masked_interpolation(known, mask[..., None] | constraints.dims)
    if callable(method):
        return method(known, mask)
    if method in BASELINES:
        return BASELINES[method](known, mask)
    if method != "model":
        raise KeyframeError(f"method: unknown method {method!r}; expected one of {', '.join(METHODS)}", param="method")
    if not mask.any(dim=1).all():
        raise KeyframeError("key frames: a window without any key frame cannot be generated")
    pad = None if pad_mask is None or not pad_mask.any() else pad_mask.expand(N, W)
    generator = generator if generator is not None else torch.Generator().manual_seed(0)
    device = next(model.denoiser.parameters()).device
    out = []
    for a in range(0, N, chunk):
        k, m = known[a:a + chunk], mask[a:a + chunk]
        p = None if pad is None else pad[a:a + chunk].to(device)
        frame = reference_frame(k, model.layout, model.skeleton.parents, m.float().argmax(1))
        canon = to_frame(k.float(), frame)
        c = None
        if constraints is not None:
            c = constraints.rows(a, a + chunk)
            if c.yaw is not None:  # facings in the row's own canonical frame
                turn = torch.as_tensor(frame.yaw, dtype=torch.float64)[:, None]
                c = FeatureConstraints(c.dims, (torch.remainder(c.yaw.double() - turn + np.pi, 2 * np.pi)
                                                - np.pi).float())
            c = c.to(device)
        g = _sample_canonical(model, canon.to(device), m.to(device), p, config, generator, c, on_step)
        if config.smooth_keys:
            g = smooth_through_keys(g, m, p, None if c is None else c.dims)
        if config.plant_feet:
            g = plant_feet(g, m.to(device), p, model.layout, model.skeleton, model.fps,
                           None if c is None else c.dims)
        g = g.cpu()
        out.append(from_frame(g, frame))
    return torch.cat(out)


def impose_keys(features: torch.Tensor, known: torch.Tensor, keyframe_mask: torch.Tensor,
                blend_frames: int = 0) -> torch.Tensor:
    """(N, T, F): ``known`` at key frames (keyframe_mask (T,) or (N, T)), ``features`` elsewhere; with
    ``blend_frames`` each key's correction is spread over that many neighbours with a linear falloff."""
    mask = keyframe_mask.expand(features.shape[:2])
    if blend_frames <= 0:
        return torch.where(mask[..., None], known, features)
    return torch.cat([blend_keyframes(features[i:i + 1], known[i:i + 1], mask[i], blend_frames)
                      for i in range(len(features))])


def inbetween_windows(model, known: torch.Tensor, keyframe_mask: torch.Tensor, pad_mask: torch.Tensor | None = None,
                      config: SampleConfig = SampleConfig(), generator: torch.Generator | None = None,
                      method="model", *, constraints: FeatureConstraints | None = None,
                      fixed: torch.Tensor | None = None, return_raw: bool = False, on_step=None):
    """``generate`` then ``impose_keys``: the path every in-between takes (``inbetween`` window by window,
    ``evaluate`` and the benchmarks), so what is scored is what users get. known (N, W, F), keyframe_mask and
    pad_mask (N, W) or (W,) as for ``generate``; ``method`` "model", a baseline's name or a baseline
    ``fn(known, keyframe_mask) -> features``. ``fixed`` (N, W) or (W,): the frames whose ``known`` value is imposed
    afterwards (None: the key frames; ``inbetween`` also fixes frames of the overlap it did not give as keys).
    Returns (N, W, F), or with ``return_raw`` (that, the generation before the overwrite)."""
    pre = generate(model, known, keyframe_mask, pad_mask, config, generator, method, constraints=constraints,
                   on_step=on_step)
    out = impose_keys(pre, known, keyframe_mask if fixed is None else fixed, config.blend_frames)
    return (out, pre) if return_raw else out


def blend_keyframes(features: torch.Tensor, known: torch.Tensor, keyframe_mask: torch.Tensor,
                    blend_frames: int) -> torch.Tensor:
    """Impose the key poses, spreading each correction over ``blend_frames`` neighbours with a linear falloff,
    so the overwrite does not make a velocity pop. features, known (S, T, F); keyframe_mask (T,)."""
    out = features.clone()
    keys = torch.nonzero(keyframe_mask).flatten().tolist()
    if blend_frames > 0 and keys:
        T = features.shape[1]
        frames = torch.arange(T)
        dist = (frames[:, None] - torch.tensor(keys)[None, :]).abs()  # (T, K)
        nearest = dist.argmin(dim=1)
        d = dist.gather(1, nearest[:, None])[:, 0].float()
        w = (1 - d / (blend_frames + 1)).clamp(min=0)
        w[keyframe_mask] = 0
        delta = (known - features)[:, keys]  # (S, K, F)
        out = out + delta[:, nearest] * w[None, :, None].to(features.dtype)
    return torch.where(keyframe_mask[None, :, None], known, out)
