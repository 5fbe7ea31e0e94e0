"""Motion files by their extension: ``load_motion`` (``.bvh``, an AMASS ``.npz``) and ``save_motion`` (``.bvh``,
``.glb``, ``.gltf``), for the API (``kinetween.api`` re-exports both) and its calls that take a Motion or a file."""

from __future__ import annotations

from pathlib import Path

from kinetween.checks import check_motion_path
from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.motion import Motion
from kinetween.errors import KinetweenError


def load_motion(path, *, body_model=None) -> Motion:
    """A ``.bvh`` file, or an AMASS ``.npz`` (``body_model``: an SMPL-H/X model file; see data/amass.py)."""
    if Path(path).suffix.lower() == ".npz":
        from kinetween.data.amass import load_amass

        return load_amass(path, body_model=body_model)
    if body_model is not None:
        raise KinetweenError(f"{path}: a body model applies to AMASS .npz motions only")
    return load_bvh(path)


def save_motion(motion: Motion, path) -> None:
    """By the extension: ``.bvh`` BVH, ``.glb`` binary glTF 2.0, ``.gltf`` glTF 2.0 JSON with the buffer embedded
    (metres; see gltf.py); any other extension is refused (KinetweenError), nothing is written."""
    ext = check_motion_path(path)
    if ext in (".glb", ".gltf"):
        from kinetween.gltf import save_gltf

        return save_gltf(motion, path)
    save_bvh(motion, path)


def _as_motion(m) -> Motion:
    return m if isinstance(m, Motion) else load_motion(m)
