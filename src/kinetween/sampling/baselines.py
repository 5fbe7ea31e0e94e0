"""The baseline methods by name (``--method``); the operations themselves live in ``data/interpolation.py``."""

from kinetween.data.interpolation import interpolation, zero_velocity

BASELINES = {"interpolation": interpolation, "zero-velocity": zero_velocity}

__all__ = ["BASELINES", "interpolation", "zero_velocity"]
