"""The sampling and stitching defaults: ``SampleConfig`` (every sampling default in one place, and the options of a
request as the CLI and the server take them), the sampler and method names, the stitching context and the one
seed check of every entry point."""

from __future__ import annotations

from dataclasses import dataclass

from kinetween.config.limits import MAX_OUTPUT_FRAMES, MAX_SEED, MAX_STEPS
from kinetween.errors import ConfigError

SAMPLER_NAMES = ("ddpm", "paper", "ddim", "dpmsolver")  # diffusion/samplers.py SAMPLERS, in this order
METHODS = ("model", "interpolation", "zero-velocity")  # in-betweening: the model or a baseline (sampling/baselines.py)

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
    # likeliest motion (a sampling temperature, not in the paper; 1 = the paper). 0.4, chosen on the validation split
    # (docs/sampling.md "Sampling temperature") as the lowest FID that keeps at least half of 1's Multimodality at
    # both 10 and 20 random keys: for the shipped d 192 model on all the data's validation split, Multimodality
    # 5.79 / 3.72 against 1's 9.48 / 7.02 (61% / 53%), FID 694 / 475 against 0.5's 793 / 507 (the d 128 model
    # needed 0.5: 0.4 was under half at 20 keys).
    noise_scale: float = 0.4
    impute: bool = False  # also impose the (noised) key poses on x_t at every step
    blend_frames: int = 0  # spread the final key-pose correction over this many neighbours (the key envelope
    # makes the correction vanish at key poses by construction, so no blend is needed: README "Key poses")
    overlap: int = 15  # frames shared by consecutive windows of a long output
    # hold still the feet the sample plants (sampling/plant.py): only leg rotations of generated frames change
    plant_feet: bool = True
    # take the kink out of the motion at each key pose (sampling/smooth_keys.py): only generated frames change
    smooth_keys: bool = True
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
                     impute: bool = False, bf16: bool = False, plant_feet: bool | None = None,
                     smooth_keys: bool | None = None) -> SampleConfig:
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
                   plant_feet=d.plant_feet if plant_feet is None else bool(plant_feet),
                   smooth_keys=d.smooth_keys if smooth_keys is None else bool(smooth_keys))


def check_seed(seed, what: str = "seed") -> int:
    """A seed every entry point accepts: an integer from 0 to MAX_SEED (ConfigError naming ``what``)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"{what}: must be an integer from 0 to {MAX_SEED}, got {seed}", param=what)
    return seed
