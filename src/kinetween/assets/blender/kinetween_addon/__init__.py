"""kinetween for Blender: in-between the key poses of the active armature's action, and stitch actions, with a
running ``kinetween serve`` (started when none answers and the ``kinetween`` command is found). Any armature: its
own bones go to the server (``rig.py``), which maps them onto the model's body (or takes the Bone mapping,
``mapping.py``) and answers on the same bones.

Blender 3.4 to 5.x (tested: 3.4.1, and 4.5.17 and 5.0.1 as the bpy module). Where the API differs (actions with
slots and layers from 4.4; ``Action.fcurves`` removed in 5.0) ``actions.py`` picks the calls by ``bpy.app.version``.
Errors are reports (status bar / Info), never a traceback dialog; every operator that changes data is an undo step.
"""

bl_info = {
    "name": "kinetween",
    "author": "kinetween",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D View / Dope Sheet > Sidebar > kinetween",
    "description": "Motion in-betweening and stitching with kinetween's diffusion model (through kinetween serve)",
    "category": "Animation",
}

import math
import time
import traceback

import bpy
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from . import client, mapping
from .actions import AddonError, Curves, action_slot
from .bvh import BVHMotion
from .panel import panels
from .rig import Rig

KEYS_PROP = "kinetween_keys"  # on a generated action: the name of the action its key poses came from


def _prefs(context):
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon else None


# --- settings ------------------------------------------------------------------------------------------------

class KinetweenPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    command: StringProperty(name="kinetween command", default="kinetween",
                            description="the kinetween command (a name on PATH or a full path, e.g. "
                            "~/.venv/bin/kinetween), used to start a server when none answers")
    auto_start: BoolProperty(name="Start server", default=True,
                             description="start `kinetween serve` on this machine when nothing answers")

    def draw(self, context):
        self.layout.prop(self, "command")
        self.layout.prop(self, "auto_start")


class KinetweenBone(bpy.types.PropertyGroup):
    joint: StringProperty(name="Joint", description="a joint of the model's body")
    bone: StringProperty(name="Bone", description="the armature's bone for this joint, or several separated by "
                         "commas (e.g. three spine bones on Spine); empty: the rig has none")


class KinetweenSettings(bpy.types.PropertyGroup):
    address: StringProperty(name="Server", default="http://127.0.0.1:8765", description="kinetween serve's address")
    status: StringProperty(name="Status", default="not connected")
    samples: IntProperty(name="Samples", default=1, min=1, max=16, description="variants to make, one action each")
    seed: IntProperty(name="Seed", default=0, min=0, description="seed of the first variant (the next ones: +1)")
    last_seed: IntProperty(name="Last seed", default=-1, description="the seed of the latest variant")
    steps: IntProperty(name="Steps", default=5, min=0, max=10000,
                       description="sampling steps (0: all of the model's diffusion steps)")
    # the library's default (SampleConfig.noise_scale; the add-on runs without kinetween installed in Blender)
    variety: FloatProperty(name="Variety", default=0.4, min=0.0, max=2.0, step=10,
                           description="scale of the starting noise: lower is closer to the likeliest motion and "
                           "less varied between seeds; 1 is the paper's")
    key_source: EnumProperty(name="Key poses", default="KEYFRAMES", items=[
        ("KEYFRAMES", "Keyed frames", "the frames of the active action that have keyframes"),
        ("MARKERS", "Markers", "the frames of the scene's timeline markers")])
    use_key_range: BoolProperty(name="From the key poses", default=True,
                                description="output from the first to the last key pose")
    frame_start: IntProperty(name="Start", default=1, description="first frame of the output")
    frame_end: IntProperty(name="End", default=81, description="last frame of the output")
    scale: FloatProperty(name="cm per unit", default=1.0, min=1e-6,
                         description="centimetres per Blender unit, for an armature on the model's own skeleton "
                         "(1: imported from kinetween's BVH at scale 1; 100: in metres). Other rigs are "
                         "retargeted, their units found from their size: 1 suits them")
    transition: IntProperty(name="Transition", default=30, min=1, max=10000,
                            description="new frames between stitched actions (at the scene's frame rate)")


# --- what the operators share ----------------------------------------------------------------------------------

def _armature(context):
    obj = context.active_object
    if obj is None or obj.type != "ARMATURE":
        raise AddonError(f"select an armature (the active object is {obj.name if obj else 'none'})")
    return obj


def _scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def _server(context):
    """(address, /api/version) of a running server, started if need be."""
    s = context.scene.kinetween
    prefs = _prefs(context)
    address = client.connect(s.address, prefs.command if prefs else "kinetween", prefs.auto_start if prefs else True)
    s.address = address
    info = client.request(address, "GET", "/api/version", timeout=10)
    s.status = f"connected: kinetween {info['kinetween']}, {info['model']['fps']:g} fps model " \
               f"({info['model']['checkpoint']})"
    return address, info


def _rig(obj, scale, info) -> tuple:
    """(the armature as a Rig, the ``map`` to send: the Bone mapping's rows, or None when they are empty)."""
    rig = Rig(obj, scale)
    table = mapping.table_of(obj.data)
    joints = mapping.body_joints(info)
    odd = [j for j in table if j not in joints]
    if odd:  # e.g. joint_Root, in a table the add-on made before it took any armature
        raise AddonError(f"Bone mapping: row {odd[0]} is not a joint of the model's body ({', '.join(joints[:4])} "
                         "...): press Fill bone mapping again, or clear the rows")
    return rig, (rig.mapping(table) if table else None)


def _keys_action(obj):
    """The action whose keys are the key poses: the active one, or the one a generated variant came from."""
    ad = obj.animation_data
    action = ad.action if ad else None
    if action is None:
        raise AddonError(f"{obj.name} has no action: key some poses first")
    source = bpy.data.actions.get(action.get(KEYS_PROP, "")) if action.get(KEYS_PROP) else None
    if source is not None:
        return source, action_slot(obj, source)
    return action, action_slot(obj, action)


class _Operator:
    """Runs ``self.run(context)``; any failure becomes one ERROR report and the panel's status line."""

    def execute(self, context):
        s = context.scene.kinetween
        wm = context.window_manager
        wm.progress_begin(0, 1)
        try:
            message = self.run(context)
        except (AddonError, client.ServerError) as e:
            return self._fail(s, str(e))
        except Exception as e:  # a bug here: one line in the report, the traceback in the console
            traceback.print_exc()
            return self._fail(s, f"{type(e).__name__}: {e} (details in the system console)")
        finally:
            wm.progress_end()
        s.status = message
        self.report({"INFO"}, message)
        return {"FINISHED"}

    def _fail(self, s, message):
        message = " ".join(message.split())
        s.status = f"error: {message}"
        self.report({"ERROR"}, message)
        return {"CANCELLED"}


def inbetween_requests(context, seeds) -> tuple:
    """What the In-between operator sends for ``seeds``: (address, rig, keys Curves, key frames, first frame, last
    frame, [request body per seed], [(key frame off the model's grid, model fps)])."""
    scene, s = context.scene, context.scene.kinetween
    obj = _armature(context)
    address, info = _server(context)
    rig, rig_map = _rig(obj, s.scale, info)
    action, slot = _keys_action(obj)
    curves = Curves(action, slot)
    if s.key_source == "MARKERS":
        frames = sorted({m.frame for m in scene.timeline_markers})
        if not frames:
            raise AddonError("Key poses is Markers, and the scene has no timeline markers")
    else:
        frames = curves.keyed_frames(rig.bones)
        if not frames:
            raise AddonError(f"action {action.name} has no keyframes on {obj.name}'s bones: key some poses first")
    start, end = (frames[0], frames[-1]) if s.use_key_range else (s.frame_start, s.frame_end)
    if end < start:
        raise AddonError(f"output range: end frame {end} is before start frame {start}")
    keys = [f for f in frames if start <= f <= end]
    if not keys:
        raise AddonError(f"no key poses in frames {start}-{end} (key poses at {', '.join(map(str, frames[:10]))})")
    fps, model_fps = _scene_fps(scene), float(info["model"]["fps"])
    exact = [(f - start) * model_fps / fps for f in keys]
    at = [int(round(a)) for a in exact]
    for i in range(1, len(at)):
        if at[i] == at[i - 1]:
            raise AddonError(f"key poses at frames {keys[i - 1]} and {keys[i]} are less than one model frame "
                             f"(1/{model_fps:g} s) apart: remove one")
    warnings = [f for f, a, e in zip(keys, at, exact) if abs(a - e) > 1e-6]
    length = int(math.ceil((end - start) * model_fps / fps - 1e-9)) + 1
    bvh = rig.bvh_text([rig.pose_matrices(curves, f) for f in keys], fps)
    bodies = [{"motion": bvh, "at": at, "length": length, "seed": seed, "num_samples": 1,
               "num_inference_steps": s.steps, "noise_scale": s.variety, "fps": fps, "include_positions": False}
              for seed in seeds]
    if rig_map is not None:
        for body in bodies:
            body["map"] = rig_map
    return address, rig, curves, keys, start, end, bodies, [(f, model_fps) for f in warnings]


def _action_name(base: str, suffix: str) -> str:
    """``base + suffix`` within Blender's 63 bytes for a name, cutting ``base`` (the seed stays readable)."""
    room = 63 - len(suffix.encode("utf-8"))
    while len(base.encode("utf-8")) > room:
        base = base[:-1]
    return base + suffix


def _location_bones(rig, curves) -> set:
    """Bones keyed in location (they keep location keys; the answer adds those it moves)."""
    return {b for b in rig.bones if curves.has(b, "location")}


def run_inbetween(op, context, seeds) -> str:
    t0 = time.perf_counter()
    address, rig, curves, keys, start, end, bodies, warnings = inbetween_requests(context, seeds)
    names = []
    for i, body in enumerate(bodies):
        context.window_manager.progress_update(i / len(bodies))
        out = client.request(address, "POST", "/api/inbetween", body)
        for warning in out.get("warnings") or []:  # what the CLI would print, e.g. a key pose moved
            op.report({"WARNING"}, f"seed {body['seed']}: {warning}")
        motion = BVHMotion(out["motions"][0]["bvh"])
        if motion.num_frames < end - start + 1:
            raise AddonError(f"the server returned {motion.num_frames} frames for frames {start}-{end}")
        motion.rows = motion.rows[:end - start + 1]
        motion.num_frames = len(motion.rows)
        action = rig.write_action(_action_name(curves.action.name, f" kinetween seed {body['seed']}"), motion, start,
                                  keep=(curves, set(keys)), location_bones=_location_bones(rig, curves))
        action[KEYS_PROP] = curves.action.name
        action["kinetween_seed"] = body["seed"]
        names.append(action.name)
    curves.action.use_fake_user = True  # kept in the file while a variant is shown
    context.scene.kinetween.last_seed = seeds[-1]
    message = f"{len(names)} variant{'s' if len(names) > 1 else ''} through {len(keys)} key poses (frames " \
              f"{start}-{end}) in {time.perf_counter() - t0:.1f} s: {', '.join(names)}"
    if warnings:
        warning = f"key poses at frames {', '.join(str(f) for f, _ in warnings)} are between the model's frames " \
                  f"(1/{warnings[0][1]:g} s apart): each is placed at the nearest model frame, and kept on its " \
                  "own frame"
        op.report({"WARNING"}, warning)
        message += f"; {warning}"
    return message


class KINETWEEN_OT_inbetween(_Operator, bpy.types.Operator):
    """Generate the motion between the key poses of the active action: one new action per variant"""
    bl_idname = "kinetween.inbetween"
    bl_label = "In-between"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        s = context.scene.kinetween
        return run_inbetween(self, context, list(range(s.seed, s.seed + s.samples)))


class KINETWEEN_OT_another(_Operator, bpy.types.Operator):
    """One more variant, with the next seed"""
    bl_idname = "kinetween.another_variant"
    bl_label = "Another variant"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        s = context.scene.kinetween
        return run_inbetween(self, context, [max(s.last_seed + 1, s.seed)])


class KINETWEEN_OT_stitch(_Operator, bpy.types.Operator):
    """Join the actions of the selected NLA strips (in time order) with generated transitions, as one new action"""
    bl_idname = "kinetween.stitch"
    bl_label = "Stitch selected actions"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        t0 = time.perf_counter()
        s = context.scene.kinetween
        obj = _armature(context)
        ad = obj.animation_data
        strips = sorted((st for tr in (ad.nla_tracks if ad else []) for st in tr.strips if st.select and st.action),
                        key=lambda st: st.frame_start)
        if len(strips) < 2:
            raise AddonError(f"select two or more NLA strips of {obj.name} to stitch (selected: {len(strips)})")
        address, info = _server(context)
        rig, rig_map = _rig(obj, s.scale, info)
        fps = _scene_fps(context.scene)
        clips, location_bones = [], set()
        for st in strips:
            slot = getattr(st, "action_slot", None)  # 4.4+: the strip's slot of its action
            curves = Curves(st.action, slot or action_slot(obj, st.action))
            a, b = (int(round(v)) for v in st.action.frame_range)
            clips.append({"motion": rig.bvh_text([rig.pose_matrices(curves, f) for f in range(a, b + 1)], fps)})
            location_bones |= _location_bones(rig, curves)
        body = {"clips": clips, "transition": s.transition, "seed": s.seed, "num_inference_steps": s.steps,
                "noise_scale": s.variety, "include_positions": False}
        if rig_map is not None:
            body["map"] = rig_map
        out = client.request(address, "POST", "/api/stitch", body)
        motion = BVHMotion(out["motion"]["bvh"])
        first = int(round(strips[0].action.frame_range[0]))
        name = _action_name("+".join(st.action.name for st in strips), f" stitch seed {s.seed}")
        action = rig.write_action(name, motion, first, location_bones=location_bones)
        action["kinetween_stitch"] = [st.action.name for st in strips]
        action["kinetween_seed"] = s.seed
        spans = ", ".join(f"{first + a}-{first + b}" for a, b in out["transitions"])
        return f"stitched {len(strips)} actions in {time.perf_counter() - t0:.1f} s: {action.name}, " \
               f"transitions at frames {spans}"


class KINETWEEN_OT_connect(_Operator, bpy.types.Operator):
    """Connect to the server (starting one if none answers and the kinetween command is found)"""
    bl_idname = "kinetween.connect"
    bl_label = "Connect"

    def run(self, context):
        _server(context)
        return context.scene.kinetween.status


class KINETWEEN_OT_map_bones(_Operator, bpy.types.Operator):
    """Fill the bone mapping with what `kinetween map` detects from the bones' names and hierarchy (one row per
    joint of the model's body); correct any row by hand. Rows that name bones are sent as the mapping"""
    bl_idname = "kinetween.map_bones"
    bl_label = "Fill bone mapping"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        obj = _armature(context)
        _, info = _server(context)
        rig = Rig(obj, context.scene.kinetween.scale)
        prefs = _prefs(context)
        try:
            detected, failure = mapping.detect(prefs.command if prefs else "kinetween",
                                               rig.bvh_text([rig.rest], _scene_fps(context.scene))), None
        except AddonError as e:
            detected, failure = None, str(e)
        joints = mapping.body_joints(info)
        mapped, empty = mapping.fill(obj.data, joints, detected, dict(zip(rig.joints, rig.bones)))
        message = f"mapped {mapped} of {len(joints)} joints" + \
            (f"; no bone for: {', '.join(empty)}" if empty else "")
        if failure:
            message = f"{failure}; fill the rows by hand ({message})"
            self.report({"WARNING"}, message)
        return message


class KINETWEEN_OT_clear_bones(_Operator, bpy.types.Operator):
    """Empty the bone mapping: the server detects the mapping from the bones' names and hierarchy"""
    bl_idname = "kinetween.clear_bones"
    bl_label = "Clear bone mapping"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        obj = _armature(context)
        obj.data.kinetween_bones.clear()
        return f"{obj.name}: bone mapping cleared (detected by the server from the bone names)"


CLASSES = [KinetweenPreferences, KinetweenBone, KinetweenSettings, KINETWEEN_OT_inbetween, KINETWEEN_OT_another,
           KINETWEEN_OT_stitch, KINETWEEN_OT_connect, KINETWEEN_OT_map_bones, KINETWEEN_OT_clear_bones] + panels()


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.kinetween = bpy.props.PointerProperty(type=KinetweenSettings)
    bpy.types.Armature.kinetween_bones = CollectionProperty(type=KinetweenBone)


def unregister():
    client.stop_servers()
    del bpy.types.Armature.kinetween_bones
    del bpy.types.Scene.kinetween
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
