"""Run inside Blender (``blender -b --factory-startup --python tests/blender_script.py -- JOBS.json OUT.json``):
import each job's file with Blender's own importer and report the armature's bones, the action's frame range and
the posed bone heads in world space at the requested frames. Used by test_blender.py."""

import builtins
import json
import runpy
import sys

import bpy

try:  # Blender 3.4's glTF mesh importer uses numpy.bool, which numpy 1.24 (Debian 12's) removed.
    import numpy

    if not hasattr(numpy, "bool"):
        numpy.bool = bool
except ImportError:  # the glTF import will say so; the BVH jobs still run
    pass

_open = builtins.open


def _open_without_u(file, mode="r", *args, **kwargs):
    # Blender 3.4's BVH importer opens with mode 'rU', which Python 3.11 rejects.
    return _open(file, mode.replace("U", "") if isinstance(mode, str) else mode, *args, **kwargs)


def _clear():
    for collection in (bpy.data.objects, bpy.data.armatures, bpy.data.meshes, bpy.data.actions):
        for item in list(collection):
            collection.remove(item)


def run(job):
    _clear()
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = round(job["fps"]), 1.0
    if job["kind"] == "bvh":
        builtins.open = _open_without_u
        try:
            bpy.ops.import_anim.bvh(filepath=job["path"], axis_forward="-Z", axis_up="Y", global_scale=1.0,
                                    frame_start=1, use_fps_scale=False, update_scene_fps=False,
                                    update_scene_duration=True, rotate_mode="NATIVE")
        finally:
            builtins.open = _open
    else:
        bpy.ops.import_scene.gltf(filepath=job["path"])
    armatures = [o for o in scene.objects if o.type == "ARMATURE"]
    arm = armatures[0]
    action = arm.animation_data.action if arm.animation_data else None
    if action is None:  # the glTF importer may keep the action on an NLA track
        tracks = arm.animation_data.nla_tracks if arm.animation_data else []
        action = next((s.action for t in tracks for s in t.strips), None)
        arm.animation_data.action = action
    if job.get("export_poses"):  # kinetween's helper: chosen frames back out as a Y-up BVH (before the heads
        # are read, so that they also show the armature is left as it was)
        helper = runpy.run_path(job["helper"])
        helper["export_key_poses"](arm, job["export_poses"], job["export_frames"], job.get("export_scale", 1.0))
    heads = {}
    for f in job["frames"]:
        scene.frame_set(f)
        bpy.context.view_layer.update()
        heads[str(f)] = {pb.name: list(arm.matrix_world @ pb.head) for pb in arm.pose.bones}
    return {"armatures": len(armatures), "bones": [b.name for b in arm.data.bones],
            "frame_range": list(action.frame_range) if action else None,
            "meshes": [o.name for o in scene.objects if o.type == "MESH"], "heads": heads}


def main():
    jobs_path, out_path = sys.argv[sys.argv.index("--") + 1:][:2]
    with _open(jobs_path) as f:
        jobs = json.load(f)
    results = [run(job) for job in jobs]
    with _open(out_path, "w") as f:
        json.dump(results, f)


main()
