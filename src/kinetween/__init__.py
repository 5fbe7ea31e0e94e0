"""kinetween: human motion in-betweening and stitching with a diffusion model."""

from kinetween.version import __version__
from kinetween.api import (SHIPPED_MODEL, Motion, inbetween_clip, inbetween_poses, load_bvh, load_model,  # noqa: E402
                           load_motion, save_bvh, save_motion, stitch)

__all__ = ["load_model", "load_bvh", "save_bvh", "load_motion", "save_motion", "inbetween", "inbetween_clip",
           "inbetween_poses", "stitch", "Motion", "SampleConfig", "SHIPPED_MODEL", "__version__"]


def __getattr__(name):
    """``SampleConfig`` and ``inbetween`` come from kinetween.api on first use (they import torch; see there)."""
    if name in ("SampleConfig", "inbetween"):
        from kinetween import api

        return getattr(api, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
