"""Render docs/blender.png with Blender itself (headless, Workbench): a kinetween .glb imported with Blender's glTF
importer, its skinned bone mesh snapshotted every few frames (key poses in orange, generated frames in blue).

    blender -b --factory-startup --python docs/blender_render.py -- RESULT.glb OUT.png KEY,FRAMES EVERY

Frames are Blender's (glTF time k / fps is frame k at the scene's rate, set here to the file's sampling rate).
"""

import sys

import bpy
from mathutils import Vector

try:  # Blender 3.4's glTF mesh importer uses numpy.bool, which numpy 1.24 removed.
    import numpy

    if not hasattr(numpy, "bool"):
        numpy.bool = bool
except ImportError:
    pass

glb, out, keys, every = sys.argv[sys.argv.index("--") + 1:][:4]
keys, every = [int(k) for k in keys.split(",")], int(every)
scene = bpy.context.scene
for obj in list(scene.objects):
    bpy.data.objects.remove(obj)
scene.render.fps = 30
bpy.ops.import_scene.gltf(filepath=glb)
arm = next(o for o in scene.objects if o.type == "ARMATURE")
skin = next(o for o in scene.objects if o.type == "MESH")
start, end = (int(round(x)) for x in arm.animation_data.action.frame_range)

# Static copies of the posed mesh at the chosen frames.
frames = sorted(set(range(start, end + 1, every)) | set(keys))
points = []
for f in frames:
    scene.frame_set(f)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = bpy.data.meshes.new_from_object(skin.evaluated_get(depsgraph))
    snap = bpy.data.objects.new(f"frame_{f}", mesh)
    snap.matrix_world = skin.matrix_world.copy()
    snap.color = (1.0, 0.45, 0.1, 1.0) if f in keys else (0.35, 0.55, 0.85, 1.0)
    scene.collection.objects.link(snap)
    points += [snap.matrix_world @ v.co for v in mesh.vertices]
arm.hide_render = skin.hide_render = True

lo = Vector([min(p[i] for p in points) for i in range(3)])
hi = Vector([max(p[i] for p in points) for i in range(3)])
center, size = (lo + hi) / 2, hi - lo
bpy.ops.mesh.primitive_plane_add(size=2 * max(size.x, size.y) + 4, location=(center.x, center.y, lo.z))
floor = bpy.context.view_layer.objects.active
floor.color = (1.0, 1.0, 1.0, 1.0)

# An orthographic camera looking across the main direction of travel, slightly from above.
along_x = size.x > size.y
width, height = (size.x if along_x else size.y) + 0.6, size.z + 0.5
cam_data = bpy.data.cameras.new("camera")
cam_data.type, cam_data.ortho_scale = "ORTHO", max(width, height * 2.4)
cam = bpy.data.objects.new("camera", cam_data)
scene.collection.objects.link(cam)
side = Vector((0.0, -1.0, 0.0)) if along_x else Vector((1.0, 0.0, 0.0))
cam.location = center + side * 10 + Vector((0, 0, 2.5))
cam.rotation_euler = (center - cam.location).to_track_quat("-Z", "Y").to_euler()
scene.camera = cam

scene.render.engine = "BLENDER_WORKBENCH"
shading = scene.display.shading
shading.light, shading.color_type = "STUDIO", "OBJECT"
shading.show_shadows, shading.show_cavity = True, True
scene.world.color = (0.96, 0.96, 0.96)
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 840, 350, 100
scene.render.image_settings.file_format, scene.render.image_settings.color_mode = "PNG", "RGB"
scene.render.image_settings.compression = 90
scene.render.filepath = out
bpy.ops.render.render(write_still=True)
print(f"rendered frames {frames} (keys {keys}) to {out}")
