"""Every path the package ships (the ``assets/`` folder beside this module, installed as package data), defined
once. Plain ``pathlib`` only: importing this imports nothing else of the package, so any layer may use it.
"""

from __future__ import annotations

from pathlib import Path

ASSETS = Path(__file__).resolve().parent / "assets"
SHIPPED_MODEL = ASSETS / "model"  # the model `kinetween inbetween` uses without --checkpoint
DEFAULT_EVALUATOR = ASSETS / "evaluator"  # the motion evaluator behind evaluate's FID / diversity
CLIPS = ASSETS / "clips"  # the sample clips (the editor's shipped clips, the demo's, the benchmarks')
SAMPLE_CLIP = CLIPS / "dataset-1_kick_normal_001.bvh"  # the clip start-up and parse-speed figures use
BLENDER = ASSETS / "blender"
BLENDER_ADDON = BLENDER / "kinetween_addon"  # the add-on `kinetween blender-addon` zips
BLENDER_EXPORT_POSES = BLENDER / "export_poses.py"
SPLIT_PINS = ASSETS / "splits" / "bandai_namco_pins.json"  # the clips whose split is fixed (data/splits.py)
PACKAGE = ASSETS.parent  # src/kinetween (whose parent goes on PYTHONPATH for a subprocess)

__all__ = ["ASSETS", "SHIPPED_MODEL", "DEFAULT_EVALUATOR", "CLIPS", "SAMPLE_CLIP", "BLENDER", "BLENDER_ADDON",
           "BLENDER_EXPORT_POSES", "SPLIT_PINS", "PACKAGE"]
