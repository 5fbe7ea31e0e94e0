"""Imported inside Blender by the add-on test scripts (``tests/blender_rig_script.py`` and the script of
``tests/test_blender_addon.py``; ``blender_helpers.run_blender`` puts this folder on the path through the "tests"
argument): the add-on installed and enabled from the CLI's zip, its preferences pointed at the test's `kinetween`
command, every POST it sends recorded, and the scene at 30 fps."""

import bpy  # first: with Blender as a Python module (the bpy package), addon_utils comes with it
import addon_utils  # isort: skip


def install_addon(args: dict):
    """-> (the ``kinetween_addon`` module, its preferences, the list the POSTs it sends are appended to as
    {"path", "body"})."""
    bpy.ops.preferences.addon_install(filepath=args["zip"])
    addon_utils.enable("kinetween_addon", default_set=True)
    import kinetween_addon

    prefs = bpy.context.preferences.addons["kinetween_addon"].preferences
    prefs.auto_start, prefs.command = False, args["kinetween"]  # the command: Fill bone mapping runs `kinetween map`
    sent = []
    request = kinetween_addon.client.request

    def recording(address, method, path, body=None, **kw):
        if method == "POST":
            sent.append({"path": path, "body": body})
        return request(address, method, path, body, **kw)

    kinetween_addon.client.request = recording
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    return kinetween_addon, prefs, sent
