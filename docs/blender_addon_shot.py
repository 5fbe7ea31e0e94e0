"""docs/blender_addon.png: the add-on's panel after an in-between of three key poses of the shipped walk (frames
1, 41 and 81; 3 variants: the one shown solid, the other two as sticks), in Blender's own UI under Xvfb. Blender
3.4 has no API to choose a sidebar tab, so xdotool clicks the kinetween tab. With ``kinetween serve --port 8877``
running and ``kinetween blender-addon --out kinetween_blender.zip`` written (about 15 s):

    BLENDER_USER_CONFIG=$(mktemp -d) BLENDER_USER_SCRIPTS=$(mktemp -d) xvfb-run -a -s "-screen 0 1600x1000x24" \\
      sh -c "blender --factory-startup --python docs/blender_addon_shot.py -- kinetween_blender.zip \\
             http://127.0.0.1:8877 docs/blender_addon.png & sleep 5; xdotool mousemove 1307 332; sleep 1; \\
             xdotool click 1; sleep 1.5; xdotool mousemove 1250 750; wait"
"""
import builtins
import sys

import addon_utils
import bpy

zip_path, address, out = sys.argv[sys.argv.index("--") + 1:][:3]
args = {"zip": zip_path, "address": address, "out": out, "keys": [1, 41, 81], "frame": 61, "shot_at": 9.0,
        "clip": "src/kinetween/assets/clips/dataset-1_walk_happy_002.bvh",
        "look_at": [-20, 90, 85], "rotation": [0.72, 0.42, 0.29, 0.47], "distance": 330}
bpy.context.preferences.view.show_splash = False
bpy.ops.preferences.addon_install(filepath=args["zip"])
addon_utils.enable("kinetween_addon", default_set=True)
bpy.context.preferences.addons["kinetween_addon"].preferences.auto_start = False
scene = bpy.context.scene
for obj in list(scene.objects):
    bpy.data.objects.remove(obj)
scene.render.fps = 30
_open = builtins.open
builtins.open = lambda f, m="r", *a, **k: _open(f, m.replace("U", "") if isinstance(m, str) else m, *a, **k)
bpy.ops.import_anim.bvh(filepath=args["clip"], axis_forward="-Z", axis_up="Y", frame_start=1, rotate_mode="NATIVE",
                        update_scene_fps=False)
builtins.open = _open
arm = bpy.context.active_object
keys = arm.animation_data.action
keys.name = "walk keys"
for fc in keys.fcurves:
    for kp in [kp for kp in fc.keyframe_points if int(round(kp.co.x)) not in args["keys"]][::-1]:
        fc.keyframe_points.remove(kp)
s = scene.kinetween
s.address, s.samples, s.seed = args["address"], 3, 0
bpy.ops.kinetween.inbetween()
# The other two variants beside the one shown, as sticks on copies of the armature.
for seed in (0, 1):
    ghost = arm.copy()
    ghost.data = arm.data.copy()
    ghost.data.display_type = "STICK"
    ghost.data.bones["joint_Root"].hide = True
    ghost.animation_data.action = bpy.data.actions[f"walk keys kinetween seed {seed}"]
    scene.collection.objects.link(ghost)
scene.frame_start, scene.frame_end = args["keys"][0], args["keys"][-1]
scene.frame_set(args["frame"])
arm.data.bones["joint_Root"].hide = True
bpy.ops.object.mode_set(mode="POSE")
for pb in arm.pose.bones:
    pb.bone.select = pb.name == "Hips"
arm.data.bones.active = arm.data.bones["Hips"]


def setup2():
    win = bpy.context.window_manager.windows[0]
    for area in win.screen.areas:
        if area.type == "VIEW_3D" and area.width > 600:
            sp = area.spaces[0]
            sp.show_region_ui = True
            sp.shading.type = "SOLID"
            sp.clip_end = 100000.0
            r3d = sp.region_3d
            r3d.view_perspective = "PERSP"
            r3d.view_location = args["look_at"]
            r3d.view_rotation = args["rotation"]
            r3d.view_distance = args["distance"]
        elif area.type == "DOPESHEET_EDITOR":
            area.spaces[0].ui_mode = "ACTION"
            with bpy.context.temp_override(window=win, area=area,
                                           region=next(r for r in area.regions if r.type == "WINDOW")):
                bpy.ops.action.view_all()


def shot():
    win = bpy.context.window_manager.windows[0]
    area = max((a for a in win.screen.areas if a.type == "VIEW_3D"), key=lambda a: a.width)
    with bpy.context.temp_override(window=win, area=area):
        bpy.ops.screen.screenshot(filepath=args["out"])
    bpy.ops.wm.quit_blender()


bpy.app.timers.register(setup2, first_interval=2.0)
bpy.app.timers.register(shot, first_interval=args.get("shot_at", 5.0))
