"""Checks a training run makes before it costs anything, and what a resumed run takes from a killed one.

- ``check_model_size``: the parameters of the model a config describes, counted on PyTorch's "meta" device (no
  memory), against the memory training them would take (weights, gradients, two Adam moments and the EMA copy:
  5 x 4 bytes a parameter) and the memory of the machine: ``--set model.d_model=100000`` is an error naming the
  setting, not a 40 GB allocation.
- ``resumed_best``: the best validation score a resumed run must beat, read from ``best/`` itself (a run killed
  between saving ``last/`` and ``best/`` has a ``last/`` whose score was never saved as a best).
"""

from __future__ import annotations

import os
from pathlib import Path

from kinetween.errors import ConfigError

BYTES_PER_PARAMETER = 20  # fp32 weights, gradients, Adam's two moments, the EMA copy
MAX_PARAMETERS = 2_000_000_000


def available_memory(device: str = "cpu") -> int | None:
    """Bytes the device can give: free GPU memory, or the machine's available memory; None when unknown."""
    import torch

    if str(device).startswith("cuda") and torch.cuda.is_available():
        try:
            return int(torch.cuda.mem_get_info(torch.device(device))[0])
        except (RuntimeError, ValueError):
            return None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def count_parameters(model_config) -> int:
    """Parameters of ``Denoiser(model_config)``, counted without allocating them."""
    import torch

    from kinetween.model.denoiser import Denoiser

    try:
        with torch.device("meta"):
            model = Denoiser(model_config)
    except (RuntimeError, ValueError) as err:
        raise ConfigError(f"model: these settings do not make a model ({' '.join(str(err).split())[:200]})") from None
    return sum(p.numel() for p in model.parameters())


def _shown(model_config) -> str:
    return ", ".join(f"model.{k}={getattr(model_config, k)}"
                     for k in ("d_model", "ff_dim", "context_layers", "denoiser_layers") if hasattr(model_config, k))


def check_model_size(model_config, device: str = "cpu") -> int:
    """The parameter count of the model, or ConfigError when training it would not fit (module docstring)."""
    n = count_parameters(model_config)
    need = n * BYTES_PER_PARAMETER
    if n > MAX_PARAMETERS:
        raise ConfigError(f"model: {_shown(model_config)} makes {n:,} parameters, more than kinetween trains "
                          f"({MAX_PARAMETERS:,}); choose smaller model settings")
    free = available_memory(device)
    if free is not None and need > free:
        raise ConfigError(f"model: {_shown(model_config)} makes {n:,} parameters, about {need / 2**30:.1f} GiB to "
                          f"train, more than the {free / 2**30:.1f} GiB {device} has free; choose smaller model "
                          "settings")
    return n


def resumed_best(out_dir, fallback: float) -> float:
    """The best score a resumed run must beat: ``best/``'s own (infinity when there is no ``best/``)."""
    from kinetween.errors import KinetweenError
    from kinetween.training.checkpoint import read_config

    best = Path(out_dir) / "best"
    if not (best / "config.json").is_file():
        return float("inf")
    try:
        value = read_config(best)["info"]["best_val"]
    except (KinetweenError, KeyError, TypeError):
        return fallback
    return float(value) if isinstance(value, (int, float)) else fallback
