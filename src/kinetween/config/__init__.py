"""Every default and limit of kinetween, without torch: the run configuration (frozen dataclasses, named presets,
``--set section.key=value`` overrides), the sampling defaults (``SampleConfig``), the stitching context, and the
limits on what one request makes. The CLI, the server, the demo and ``evaluate`` read them here; importing this
package (or ``kinetween``) does not import torch.

The resolved run config is written beside every checkpoint as JSON, so a checkpoint describes itself.

One module per part, every name importable from ``kinetween.config`` as well:

    limits.py      MAX_OUTPUT_FRAMES, MAX_SAMPLES, MAX_STEPS, MAX_SEED, ...: what one request may make
    sample.py      SampleConfig, check_seed, SAMPLER_NAMES, METHODS, STITCH_CONTEXT: sampling and stitching
    model.py       ModelConfig                      the run config's ``model`` section
    diffusion.py   DiffusionConfig                  its ``diffusion`` section
    train.py       TrainConfig, LossWeights         its ``train`` section (and KEYFRAME_PATTERNS)
    run.py         Config, config_to_json, config_from_json: the three sections together, and their JSON
    presets.py     PRESETS (paper, small, tiny), MODEL_PRESETS, get_preset
    overrides.py   apply_overrides: ``--set section.key=value``
"""

from kinetween.config.limits import (MAX_CONTEXT, MAX_GENERATED_FRAMES, MAX_JOBS, MAX_OUTPUT_FRAMES,  # noqa: F401
                                     MAX_RENDER_FRAMES, MAX_SAMPLES, MAX_SEED, MAX_STEPS)
from kinetween.config.sample import METHODS, SAMPLER_NAMES, STITCH_CONTEXT, SampleConfig, check_seed  # noqa: F401
from kinetween.config.model import BASELINE_CURVES, ENVELOPE_SHAPES, PARAMETERIZATIONS, ModelConfig  # noqa: F401
from kinetween.config.diffusion import BETA_SCHEDULES, DiffusionConfig  # noqa: F401
from kinetween.config.train import KEYFRAME_PATTERNS, LossWeights, TrainConfig  # noqa: F401
from kinetween.config.run import Config, config_from_json, config_to_json  # noqa: F401
from kinetween.config.presets import (MIXTURE_TASK, MIXTURE_USERS, MODEL_PRESETS, PRESETS,  # noqa: F401
                                      TASK_TRAINING, get_preset)
from kinetween.config.overrides import _convert, _replace_path, apply_overrides  # noqa: F401
