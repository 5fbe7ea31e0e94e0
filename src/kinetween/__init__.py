"""kinetween: human motion in-betweening and stitching with a diffusion model.

The public API is ``kinetween.api``'s; importing it loads numpy and the BVH reader, never torch (the functions that
sample import it when called)."""

from kinetween.version import __version__  # noqa: E402
from kinetween.api import (SHIPPED_MODEL, InbetweenRequest, Motion, inbetween, inbetween_clip,  # noqa: E402
                           inbetween_poses, load_bvh, load_model, load_motion, run_inbetween, save_bvh, save_motion,
                           stitch)
from kinetween.config import SampleConfig  # noqa: E402

__all__ = ["load_model", "load_bvh", "save_bvh", "load_motion", "save_motion", "inbetween", "inbetween_clip",
           "inbetween_poses", "stitch", "run_inbetween", "InbetweenRequest", "Motion", "SampleConfig",
           "SHIPPED_MODEL", "__version__"]
