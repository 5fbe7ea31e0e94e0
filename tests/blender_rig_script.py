"""Run inside Blender by test_blender_rig.py (``blender -b --factory-startup --python THIS -- ARGS``, ARGS a JSON
object): the add-on on an armature that is not the model's skeleton. The test builds a Mixamo-style rig
(``mixamorig:`` names, rolls of its own, bones along the limbs, an extra spine bone, a forearm twist bone, two
finger bones per hand, a prop bone as a second root, a mix of rotation modes, the object turned and moved), poses
it as an imported fixture clip moves, and records what the operators send and make: bone heads, tails and world
matrices per frame."""

import builtins
import json
import math
import sys
import traceback

# isort: off
import bpy  # first: with Blender as a Python module (the bpy package), mathutils comes with it
from mathutils import Matrix, Quaternion, Vector
# isort: on

args = json.loads(sys.argv[sys.argv.index("--") + 1])
out = {"blender": bpy.app.version_string}
sys.path.insert(0, args["tests"])
from blender_addon_setup import install_addon  # noqa: E402

kinetween_addon, prefs, sent = install_addon(args)
scene = bpy.context.scene
s = scene.kinetween

# The Mixamo-style rig: (bone, its joint in the clip or None for an extra bone, parent bone). Extra bones:
# (where its head is, between which clip joints' rest heads).
P = "mixamorig:"
BONES = [(P + "Hips", "Hips", None), (P + "Spine", "Spine", P + "Hips"), (P + "Spine1", None, P + "Spine"),
         (P + "Spine2", "Chest", P + "Spine1"), (P + "Neck", "Neck", P + "Spine2"), (P + "Head", "Head", P + "Neck")]
for side, s_ in (("Left", "L"), ("Right", "R")):
    BONES += [(P + f"{side}Shoulder", f"Shoulder_{s_}", P + "Spine2"),
              (P + f"{side}Arm", f"UpperArm_{s_}", P + f"{side}Shoulder"),
              (P + f"{side}ForeArm", f"LowerArm_{s_}", P + f"{side}Arm"),
              (P + f"{side}ForeArmTwist", None, P + f"{side}ForeArm"),
              (P + f"{side}Hand", f"Hand_{s_}", P + f"{side}ForeArm"),
              (P + f"{side}HandIndex1", None, P + f"{side}Hand"),
              (P + f"{side}HandIndex2", None, P + f"{side}HandIndex1"),
              (P + f"{side}UpLeg", f"UpperLeg_{s_}", P + "Hips"),
              (P + f"{side}Leg", f"LowerLeg_{s_}", P + f"{side}UpLeg"),
              (P + f"{side}Foot", f"Foot_{s_}", P + f"{side}Leg"),
              (P + f"{side}ToeBase", f"Toes_{s_}", P + f"{side}Foot")]
BONES.append(("prop", None, None))  # a second root bone (a prop on the floor): the BVH gets a joint above both
EXTRA_HEADS = {P + "Spine1": ("Spine", "Chest", 0.5), "prop": ("Toes_L", "Toes_R", 0.5)}
for side, s_ in (("Left", "L"), ("Right", "R")):
    EXTRA_HEADS[P + f"{side}ForeArmTwist"] = (f"LowerArm_{s_}", f"Hand_{s_}", 0.5)
    EXTRA_HEADS[P + f"{side}HandIndex1"] = (f"LowerArm_{s_}", f"Hand_{s_}", 1.35)
    EXTRA_HEADS[P + f"{side}HandIndex2"] = (f"LowerArm_{s_}", f"Hand_{s_}", 1.6)
# Rigify / Blender-style names: "root" on the floor above everything, the hips on "spine", four spine bones
# (one more than the clip), fingers "f_index.01.L" and ".02.L", no twist bones.
RIGIFY = [("root", None, None), ("spine", "Hips", "root"), ("spine.001", "Spine", "spine"),
          ("spine.002", None, "spine.001"), ("spine.003", "Chest", "spine.002"), ("neck", "Neck", "spine.003"),
          ("head", "Head", "neck")]
for s_ in "LR":
    RIGIFY += [(f"shoulder.{s_}", f"Shoulder_{s_}", "spine.003"),
               (f"upper_arm.{s_}", f"UpperArm_{s_}", f"shoulder.{s_}"),
               (f"forearm.{s_}", f"LowerArm_{s_}", f"upper_arm.{s_}"), (f"hand.{s_}", f"Hand_{s_}", f"forearm.{s_}"),
               (f"f_index.01.{s_}", None, f"hand.{s_}"), (f"f_index.02.{s_}", None, f"f_index.01.{s_}"),
               (f"thigh.{s_}", f"UpperLeg_{s_}", "spine"), (f"shin.{s_}", f"LowerLeg_{s_}", f"thigh.{s_}"),
               (f"foot.{s_}", f"Foot_{s_}", f"shin.{s_}"), (f"toe.{s_}", f"Toes_{s_}", f"foot.{s_}")]
RIGIFY_HEADS = {"root": ("Toes_L", "Toes_R", 0.5), "spine.002": ("Spine", "Chest", 0.5)}
for s_ in "LR":
    RIGIFY_HEADS[f"f_index.01.{s_}"] = (f"LowerArm_{s_}", f"Hand_{s_}", 1.35)
    RIGIFY_HEADS[f"f_index.02.{s_}"] = (f"LowerArm_{s_}", f"Hand_{s_}", 1.6)
HIPS = {b for b, j, _ in BONES + RIGIFY if j == "Hips"}
MODES = ["QUATERNION", "XYZ", "ZXY", "QUATERNION", "YZX"]  # each bone's rotation mode, in turn
_open = builtins.open


def import_clip():
    builtins.open = lambda f, m="r", *a, **k: _open(f, m.replace("U", "") if isinstance(m, str) else m, *a, **k)
    try:
        bpy.ops.import_anim.bvh(filepath=args["clip"], axis_forward="-Z", axis_up="Y", global_scale=1.0,
                                frame_start=1, use_fps_scale=False, update_scene_fps=False, rotate_mode="NATIVE")
    finally:
        builtins.open = _open
    return bpy.context.active_object


def build_rig(source, name, bones, extra_heads, standing):
    """An armature beside ``source`` (the clip's): its rest pose the clip standing at its first frame (``standing``:
    ``world_deltas`` there; the clip's own rest pose has every bone on one line), tails along each bone to its
    first child, rolls of its own; the object turned 90 degrees about Z and moved."""
    rest = {n: head for n, (_, head) in standing.items()}
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    heads = {}
    for b, joint, _ in bones:
        if joint is not None:
            heads[b] = rest[joint]
        else:
            a, c, t = extra_heads[b]
            heads[b] = rest[a].lerp(rest[c], t)
    children = {}
    for b, _, parent in bones:
        children.setdefault(parent, []).append(b)
    edit = {}
    for k, (b, _, parent) in enumerate(bones):
        e = data.edit_bones.new(b)
        e.head = heads[b]
        kids = [c for c in children.get(b, []) if "Twist" not in c]
        if kids and (heads[kids[0]] - heads[b]).length > 1e-3:
            e.tail = heads[kids[0]]
        else:  # a leaf (or a bone whose child starts at its head): along its parent's direction
            d = (heads[b] - heads[parent]) if parent else Vector((0, 0, 1))
            e.tail = heads[b] + (d.normalized() if d.length > 1e-6 else Vector((0, 0, 1))) * 6.0
        e.roll = math.radians(35.0 + 47.0 * k)
        if parent:
            e.parent = edit[parent]
        edit[b] = e
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.rotation_euler = (0.0, 0.0, math.radians(90.0))
    obj.location = (30.0, -20.0, 0.0)
    for k, pb in enumerate(obj.pose.bones):
        pb.rotation_mode = MODES[k % len(MODES)]
    bpy.context.view_layer.update()
    return obj


def world_deltas(source, frame):
    """{clip joint: (world rotation taking its rest to its pose at ``frame``, world head)}."""
    scene.frame_set(frame)
    out = {}
    for pb in source.pose.bones:
        g = (source.matrix_world @ pb.matrix).to_3x3().normalized() @ \
            (source.matrix_world @ pb.bone.matrix_local).to_3x3().normalized().inverted()
        out[pb.name] = (g, source.matrix_world @ pb.head)
    return out


def own_rotation(bone, k, frame):
    """Bones the clip has not: a curl of the fingers and a turn of the twist and prop bones that change with the
    frame; a rig's root bone stays."""
    if bone == "root":
        return Quaternion()
    angle = math.radians(10.0 + 25.0 * math.sin(0.15 * frame + k))
    axis = Vector((1.0, 0.0, 0.0)) if "index" in bone.lower() else Vector((0.0, 1.0, 0.0))
    return Quaternion(axis, angle)


def pose_like(obj, bones, deltas, frame, standing):
    """Pose ``obj`` at ``frame``: each bone with a clip joint turned from its rest (the clip's ``standing`` pose)
    as the clip's joint is, the hips
    placed at the clip's, in the armature's space (which is the clip's world: the rig is the clip's pose,
    turned and moved with its object); the others with their own local rotation. Returns {bone: (local location,
    local rotation quaternion)}."""
    pose, out = {}, {}
    for k, (b, joint, parent) in enumerate(bones):
        rest = obj.data.bones[b].matrix_local
        q_mat = rest.copy() if parent is None else pose[parent] @ obj.data.bones[parent].matrix_local.inverted() @ rest
        if joint is not None:
            g = deltas[joint][0] @ standing[joint][0].inverted()
            rot = (q_mat.to_3x3().normalized().inverted() @ g @ rest.to_3x3().normalized()).to_quaternion()
        else:
            rot = own_rotation(b, k, frame)
        loc = Vector((0.0, 0.0, 0.0))
        if joint == "Hips":
            target = deltas[joint][1]
            loc = q_mat.to_3x3().normalized().inverted() @ (target - q_mat.translation)
        pose[b] = q_mat @ Matrix.LocRotScale(loc, rot, Vector((1.0, 1.0, 1.0)))
        out[b] = (loc, rot)
    return out


def key_action(obj, name, bones, frames, source, src_frames, standing, location=True):
    """A new action on ``obj`` keyed at ``frames`` with the poses of ``source``'s ``src_frames``; ``location``:
    key the hips' and root bones' locations too (else only rotations: the hips stay at their rest place)."""
    action = bpy.data.actions.new(name)
    if obj.animation_data is None:
        obj.animation_data_create()
    obj.animation_data.action = action
    for f, sf in zip(frames, src_frames):
        values = pose_like(obj, bones, world_deltas(source, sf), sf, standing)
        for b, (loc, rot) in values.items():
            pb = obj.pose.bones[b]
            if pb.rotation_mode == "QUATERNION":
                pb.rotation_quaternion = rot
                pb.keyframe_insert("rotation_quaternion", frame=f, group=b)
            else:
                pb.rotation_euler = rot.to_euler(pb.rotation_mode)
                pb.keyframe_insert("rotation_euler", frame=f, group=b)
            if location and (obj.data.bones[b].parent is None or b in HIPS):
                pb.location = loc
                pb.keyframe_insert("location", frame=f, group=b)
    return action


def run(op, **kw):
    try:
        return {"result": sorted(getattr(bpy.ops.kinetween, op)(**kw)), "status": s.status}
    except RuntimeError as e:
        return {"error": str(e), "status": s.status}


def record(obj, action, frames):
    """{frame: {bone: [head, tail, world matrix rows]}} with ``action`` assigned (Blender's own evaluation)."""
    obj.animation_data.action = action
    res = {}
    for f in frames:
        scene.frame_set(f)
        res[f] = {pb.name: [list(obj.matrix_world @ pb.head), list(obj.matrix_world @ pb.tail),
                            [list(r) for r in obj.matrix_world @ pb.matrix]] for pb in obj.pose.bones}
    return res


def fcs(action):
    """The action's F-curves: its first slot's channelbag from 4.4 (action.fcurves is gone in 5.0)."""
    if bpy.app.version >= (4, 4, 0):
        from bpy_extras import anim_utils
        return anim_utils.action_get_channelbag_for_slot(action, action.slots[0]).fcurves
    return action.fcurves


def new_actions(before):
    return [a for a in bpy.data.actions if a.name not in before]


try:
    source = import_clip()
    keys = args["keys"]
    standing = world_deltas(source, 1)
    rig = build_rig(source, "Mixamo", BONES, EXTRA_HEADS, standing)
    out["rest"] = {b.name: [list(r) for r in rig.matrix_world @ b.matrix_local] for b in rig.data.bones}
    out["rolls"] = {}
    bpy.ops.object.mode_set(mode="EDIT")
    out["rolls"] = {e.name: e.roll for e in rig.data.edit_bones}
    bpy.ops.object.mode_set(mode="OBJECT")
    key_poses = key_action(rig, "mixamo keys", BONES, keys, source, keys, standing)
    out["keyed"] = record(rig, key_poses, keys)
    rig.animation_data.action = key_poses
    s.address, s.samples, s.seed = args["address"], 1, 0
    before = {a.name for a in bpy.data.actions}
    out["inbetween"] = run("inbetween")
    made = new_actions(before)
    out["made"] = [a.name for a in made]
    out["inbetween_sent"] = list(sent)
    if made:
        out["heads"] = record(rig, made[0], range(keys[0], keys[-1] + 1))
        out["paths"] = sorted({fc.data_path.rsplit(".", 1)[1] for fc in fcs(made[0])})
        out["location_bones"] = sorted({fc.data_path.split('"')[1] for fc in fcs(made[0])
                                        if fc.data_path.endswith("location")})

    # A Rigify-style rig, keyed in rotation only: found from its names too, every key pose exact, location keys on
    # the bone the answer moves.
    rigify = build_rig(source, "Rigify", RIGIFY, RIGIFY_HEADS, standing)
    rigify_keys = key_action(rigify, "rigify keys", RIGIFY, keys, source, keys, standing, location=False)
    out["rigify_rest"] = {b.name: [list(r) for r in rigify.matrix_world @ b.matrix_local] for b in rigify.data.bones}
    out["rigify_keyed"] = record(rigify, rigify_keys, keys)
    rigify.animation_data.action = rigify_keys
    sent.clear()
    out["rigify"] = run("inbetween")
    out["rigify_sent"] = list(sent)
    if rigify.animation_data.action is not rigify_keys:
        out["rigify_heads"] = record(rigify, rigify.animation_data.action, range(keys[0], keys[-1] + 1))
        out["rigify_location_bones"] = sorted({fc.data_path.split('"')[1] for fc in fcs(rigify.animation_data.action)
                                               if fc.data_path.endswith("location")})
    bpy.context.view_layer.objects.active = rig

    # The Bone mapping as an override: filled by `kinetween map`, then sent as the map; the same answer.
    rig.animation_data.action = key_poses
    out["fill"] = run("map_bones")
    out["rows"] = {e.joint: e.bone for e in rig.data.kinetween_bones}
    sent.clear()
    out["mapped"] = run("inbetween")
    out["mapped_sent"] = list(sent)
    made = rig.animation_data.action
    out["mapped_heads"] = record(rig, made, range(keys[0], keys[-1] + 1)) if made is not key_poses else None
    rig.data.kinetween_bones.clear()

    # Stitch two actions of the rig (NLA strips): frames 1-30 and 31-60 of the clip, every frame keyed.
    first = key_action(rig, "mixamo first", BONES, list(range(1, 31)), source, list(range(1, 31)), standing)
    second = key_action(rig, "mixamo second", BONES, list(range(1, 31)), source, list(range(31, 61)), standing)
    out["stitch_inputs"] = {"first": record(rig, first, range(1, 31)), "second": record(rig, second, range(1, 31))}
    rig.animation_data.action = None
    track = rig.animation_data.nla_tracks.new()
    for start, action in ((1, first), (100, second)):
        track.strips.new(action.name, start, action).select = True
    s.transition = 16
    sent.clear()
    out["stitch"] = run("stitch")
    out["stitch_sent"] = list(sent)
    stitched = next((a for a in bpy.data.actions if "kinetween_stitch" in a), None)
    for t in list(rig.animation_data.nla_tracks):
        rig.animation_data.nla_tracks.remove(t)
    if stitched is not None:
        out["stitch_heads"] = record(rig, stitched, range(1, int(stitched.frame_range[1]) + 1))

    # Names the detection does not know: refused, then mapped by hand in the Bone mapping.
    rename = {b: f"b{k:02d}" if b != "prop" else b for k, (b, _, _) in enumerate(BONES)}
    unknown = [(rename[b], j, rename[p] if p else None) for b, j, p in BONES]
    plain = build_rig(source, "Plain", unknown, {rename[b]: v for b, v in EXTRA_HEADS.items()}, standing)
    plain_keys = key_action(plain, "plain keys", unknown, keys, source, keys, standing)
    before = {a.name for a in bpy.data.actions}
    out["plain_refused"] = run("inbetween")
    out["plain_refused_made"] = [a.name for a in new_actions(before)]
    out["plain_fill"] = run("map_bones")  # `kinetween map` finds nothing: empty rows to fill, and why
    out["plain_rows"] = {e.joint: e.bone for e in plain.data.kinetween_bones}
    groups = {}
    for b, j, _ in unknown:
        if j is not None:
            groups.setdefault(j, []).append(b)
    groups["Spine"] = [rename[P + "Spine"], rename[P + "Spine1"]]
    for side in ("Left", "Right"):
        groups[f"LowerArm_{side[0]}"].append(rename[P + f"{side}ForeArmTwist"])
    plain.data.kinetween_bones.clear()
    for joint, names in groups.items():
        e = plain.data.kinetween_bones.add()
        e.joint, e.bone = joint, ", ".join(names)
    sent.clear()
    out["plain"] = run("inbetween")
    out["plain_sent"] = list(sent)
    if plain.animation_data.action is not plain_keys:
        out["plain_heads"] = record(plain, plain.animation_data.action, range(keys[0], keys[-1] + 1))
    out["plain_rename"] = rename

    # An armature with no legs: a one-line refusal naming what is missing, nothing made, the action unchanged.
    legless = [b for b in BONES if "Leg" not in b[0] and "Foot" not in b[0] and "Toe" not in b[0]]
    legless_rig = build_rig(source, "NoLegs", legless, EXTRA_HEADS, standing)
    key_action(legless_rig, "no legs keys", legless, keys, source, keys, standing)
    before = {a.name for a in bpy.data.actions}
    out["nolegs"] = run("inbetween")
    out["nolegs_made"] = [a.name for a in new_actions(before)]
    out["nolegs_action"] = legless_rig.animation_data.action.name
except Exception:
    out["exception"] = traceback.format_exc()
with _open(args["out"], "w") as f:
    json.dump(out, f)
