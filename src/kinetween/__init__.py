"""kinetween: human motion in-betweening and stitching with a diffusion model.

The public API (``kinetween.api``) is loaded on first use of one of its names, so that a command that needs none of
it (``kinetween --help``) or a submodule imported on its own does not pay for numpy and the BVH reader; the names
that need torch (``SampleConfig``, ``inbetween``) import it only then too."""

from kinetween.version import __version__

__all__ = ["load_model", "load_bvh", "save_bvh", "load_motion", "save_motion", "inbetween", "inbetween_clip",
           "inbetween_poses", "stitch", "Motion", "SampleConfig", "SHIPPED_MODEL", "__version__"]


def __getattr__(name):
    if name in __all__:
        from kinetween import api

        value = getattr(api, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
