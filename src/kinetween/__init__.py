"""kinetween: human motion in-betweening and stitching with a diffusion model."""

__version__ = "0.1.0"

from kinetween.api import (SHIPPED_MODEL, Motion, SampleConfig, inbetween, inbetween_clip, inbetween_poses,  # noqa: E402
                           load_bvh, load_model, load_motion, save_bvh, save_motion, stitch)

__all__ = ["load_model", "load_bvh", "save_bvh", "load_motion", "save_motion", "inbetween", "inbetween_clip",
           "inbetween_poses", "stitch", "Motion", "SampleConfig", "SHIPPED_MODEL", "__version__"]
