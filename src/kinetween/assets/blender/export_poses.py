"""Blender helper: write an armature's key poses as a BVH for ``kinetween inbetween --poses KEYS.bvh --at ...``.

Blender's BVH exporter writes its own Z-up armature space and every frame of a range; kinetween wants Y up (like
the BVH files it reads) and, for ``--poses``, one frame per key pose. This script exports only the keyed frames
(or the frames you list), turned to Y up, in the units the armature was imported with (scale 1: centimetres for
kinetween's files), and prints an ``--at`` list that keeps the keys' spacing.

Use (Blender 3.x/4.x): select the armature, open this file in the Text Editor, set OUT / FRAMES / SCALE below and
press Run Script; or headless ``blender -b scene.blend --python export_poses.py -- KEYS.bvh [FRAME ...]``.
The armature is left as it was.
"""

import math
import os
import sys
import tempfile

import bpy
from mathutils import Matrix

OUT = "//key_poses.bvh"  # "//" is the .blend file's folder
FRAMES = []  # e.g. [1, 41, 81]; empty: every keyed frame (an imported clip is keyed on every frame)
SCALE = 1.0  # 1 for an armature imported from BVH at scale 1 (cm); 100 for one imported from kinetween's .glb


def keyed_frames(arm) -> list:
    """The frames that carry a key on the armature's action, in order."""
    action = arm.animation_data.action if arm.animation_data else None
    if action is None:
        raise RuntimeError(f"{arm.name} has no action: key some poses first")
    return sorted({int(round(k.co.x)) for fc in action.fcurves for k in fc.keyframe_points})


def _turn(arm, angle):
    """Bake a rotation about X into the armature's data (what Blender's BVH importer does to go Z up)."""
    arm.matrix_world = Matrix.Rotation(angle, 4, "X")
    bpy.ops.object.transform_apply(location=False, rotation=True, scale=False)


def export_key_poses(arm, path, frames=None, scale=1.0) -> list:
    """Write ``frames`` (default: the keyed frames) of armature object ``arm`` to ``path`` as a Y-up BVH, one BVH
    frame per pose. Returns the frames written."""
    frames = list(frames) if frames else keyed_frames(arm)
    if not frames:
        raise RuntimeError(f"{arm.name}: no key poses to export")
    scene = bpy.context.scene
    saved_frame, saved_matrix = scene.frame_current, arm.matrix_world.copy()
    if bpy.context.object is not None and bpy.context.object.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj == arm)
    bpy.context.view_layer.objects.active = arm
    _turn(arm, -math.pi / 2)  # Blender Z up -> Y up, in the data the exporter reads
    header, lines = None, []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for i, f in enumerate(frames):
                one = os.path.join(tmp, f"{i}.bvh")
                # Two frames, as the exporter takes start = end = 0 to mean the scene's whole range.
                bpy.ops.export_anim.bvh(filepath=one, frame_start=f, frame_end=f + 1, global_scale=scale,
                                        rotate_mode="NATIVE", root_transform_only=False)
                with open(one) as fh:
                    text = fh.read()
                head, motion = text.split("MOTION\n", 1)
                header = header or head
                lines.append(motion.splitlines()[2])  # frame f, after "Frames:" and "Frame Time:"
    finally:
        _turn(arm, math.pi / 2)
        arm.matrix_world = saved_matrix
        scene.frame_set(saved_frame)
    fps = scene.render.fps / scene.render.fps_base
    with open(path, "w") as fh:
        fh.write(f"{header}MOTION\nFrames: {len(lines)}\nFrame Time: {1.0 / fps:.6f}\n" + "\n".join(lines) + "\n")
    return frames


def _main():
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    path = args[0] if args else bpy.path.abspath(OUT)
    frames = [int(a) for a in args[1:]] or FRAMES or None
    arm = bpy.context.object if bpy.context.object and bpy.context.object.type == "ARMATURE" else next(
        o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    written = export_key_poses(arm, path, frames, SCALE)
    fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    seconds = [(f - written[0]) / fps for f in written]
    print(f"wrote {len(written)} key poses from frames {written} to {path}")
    # --at counts output frames at the model's rate (15 fps for the shipped model), not the scene's.
    print(f"at {', '.join(f'{s:.2f}' for s in seconds)} s: for a 15 fps model, "
          f"--at {','.join(str(round(s * 15)) for s in seconds)}")


if __name__ == "__main__":
    _main()
