"""The Blender add-on in real Blender (headless): ``kinetween blender-addon`` writes the zip, a fresh Blender (its
own user folders) installs and enables it, imports a shipped clip, keeps three frames' keys as key poses, and runs
the add-on's operators against a ``kinetween serve`` started here. The new actions' bone heads are compared with
the API's own output for the requests the add-on sent, sent again by this test. Skipped where Blender is missing.

One server and one Blender run for the whole file (about 15-20 s on two busy cores). Undo is not exercised: headless
Blender has no window, which ``ed.undo`` needs; the operators' ``bl_options`` are checked instead.
"""

import os

import numpy as np
import pytest
from blender_helpers import free_port, needs_blender, post, run_blender, serve_fixture, to_blender  # noqa: F401

from kinetween.assets import CLIPS
from kinetween.data.bvh import load_bvh, read_bvh_text
from kinetween.data.kinematics import global_positions
from kinetween.sampling.inbetween import SampleConfig

CLIP = CLIPS / "dataset-2_run_active_001.bvh"
KEYS = [1, 21, 41]  # Blender frames (BVH frame k is frame 1 + k) kept as key poses: 30 fps, so model frames 0, 10, 20

pytestmark = needs_blender

SCRIPT = r'''
import builtins, json, sys, traceback
import bpy  # first: with Blender as a Python module (the bpy package), mathutils comes with it
from mathutils import Euler

args = json.loads(sys.argv[sys.argv.index("--") + 1])
out = {"blender": bpy.app.version_string}
sys.path.insert(0, args["tests"])
from blender_addon_setup import install_addon
kinetween_addon, prefs, sent = install_addon(args)
out["enabled"] = "kinetween_addon" in bpy.context.preferences.addons

scene = bpy.context.scene
_open = builtins.open
def import_clip():
    # Blender 3.4's BVH importer opens with mode 'rU', which Python 3.11 rejects.
    builtins.open = lambda f, m="r", *a, **k: _open(f, m.replace("U", "") if isinstance(m, str) else m, *a, **k)
    try:
        bpy.ops.import_anim.bvh(filepath=args["clip"], axis_forward="-Z", axis_up="Y", global_scale=1.0,
                                frame_start=1, use_fps_scale=False, update_scene_fps=False, rotate_mode="NATIVE")
    finally:
        builtins.open = _open
    return bpy.context.active_object

def run(op, **kw):
    """The operator's result, or the message of its ERROR report (which bpy.ops raises as RuntimeError)."""
    try:
        return {"result": sorted(getattr(bpy.ops.kinetween, op)(**kw)), "status": scene.kinetween.status}
    except RuntimeError as e:
        return {"error": str(e), "status": scene.kinetween.status}

def heads(obj, action, frames):
    obj.animation_data.action = action
    res = {}
    for f in frames:
        scene.frame_set(f)
        res[f] = {pb.name: list(obj.matrix_world @ pb.head) for pb in obj.pose.bones}
    return res

def fcs(action):
    """The action's F-curves: its first slot's channelbag from 4.4 (action.fcurves is gone in 5.0)."""
    if bpy.app.version >= (4, 4, 0):
        from bpy_extras import anim_utils
        return anim_utils.action_get_channelbag_for_slot(action, action.slots[0]).fcurves
    return action.fcurves

def fcurve_values(action, frames):
    return {f"{fc.data_path}[{fc.array_index}]": [fc.evaluate(f) for f in frames] for fc in fcs(action)}

try:
    arm = import_clip()
    full = arm.animation_data.action
    out["full_heads"] = heads(arm, full, range(1, 69))
    keys = full.copy()
    keys.name = "keys"
    for fc in fcs(keys):
        for kp in [kp for kp in fc.keyframe_points if int(round(kp.co.x)) not in args["keys"]][::-1]:
            fc.keyframe_points.remove(kp)
    arm.animation_data.action = keys
    key_values = fcurve_values(keys, args["keys"])
    s = scene.kinetween
    s.address, s.samples, s.seed = args["address"], 2, 0
    out["inbetween"] = run("inbetween")
    out["another"] = run("another_variant")
    variants = sorted((a for a in bpy.data.actions if "kinetween_keys" in a), key=lambda a: a["kinetween_seed"])
    out["variants"] = []
    for a in variants:
        values = fcurve_values(a, args["keys"])
        worst = max(abs(x - y) for k, v in key_values.items() for x, y in zip(v, values[k]))
        out["variants"].append({"name": a.name, "seed": a["kinetween_seed"], "users": a.use_fake_user,
                                "key_value_diff": worst, "frame_range": list(a.frame_range),
                                "heads": heads(arm, a, range(args["keys"][0], args["keys"][-1] + 1))})
    out["sent"] = list(sent)

    # A key between two model frames (frame 42 at 30 fps is model frame 20.5): placed at 20, a warning, and the
    # key pose itself still on frame 42.
    odd_keys = full.copy()
    odd_keys.name = "odd keys"
    for fc in fcs(odd_keys):
        for kp in [kp for kp in fc.keyframe_points if int(round(kp.co.x)) not in (1, 21, 42)][::-1]:
            fc.keyframe_points.remove(kp)
    arm.animation_data.action = odd_keys
    s.samples = 1
    sent.clear()
    out["off_grid"] = run("inbetween")
    out["off_grid_at"] = sent[0]["body"]["at"]
    made = arm.animation_data.action
    want, got = fcurve_values(odd_keys, [42]), fcurve_values(made, [42])
    out["off_grid_key_diff"] = max(abs(v[0] - got[k][0]) for k, v in want.items())
    arm.animation_data.action = keys

    # Undo needs a window (bpy.ops.ed.undo's poll fails headless): what can be checked here is that every
    # operator that changes data is an undo step.
    out["undo"] = {op.bl_idname: sorted(op.bl_options) for op in (kinetween_addon.KINETWEEN_OT_inbetween,
                   kinetween_addon.KINETWEEN_OT_another, kinetween_addon.KINETWEEN_OT_stitch,
                   kinetween_addon.KINETWEEN_OT_map_bones, kinetween_addon.KINETWEEN_OT_clear_bones)}

    # Stitch: the full clip with itself, through two selected NLA strips.
    track = arm.animation_data.nla_tracks.new()
    for start in (1, 200):
        track.strips.new(f"run {start}", start, full).select = True
    arm.animation_data.action = None
    sent.clear()
    s.transition = 20
    out["stitch"] = run("stitch")
    stitched = next((a for a in bpy.data.actions if "kinetween_stitch" in a), None)
    for t in list(arm.animation_data.nla_tracks):
        arm.animation_data.nla_tracks.remove(t)
    if stitched is not None:
        out["stitch_heads"] = heads(arm, stitched, range(1, int(stitched.frame_range[1]) + 1))
    out["stitch_sent"] = list(sent)

    # A renamed rig: mapped by the server from its names; then through the Bone mapping, the same answer.
    other = import_clip()
    for b in other.data.bones:
        b.name = "rig:" + b.name
    moved = other.animation_data.action
    moved.name = "renamed keys"
    for fc in fcs(moved):
        for kp in [kp for kp in fc.keyframe_points if int(round(kp.co.x)) not in args["keys"]][::-1]:
            fc.keyframe_points.remove(kp)
    s.samples = 1
    sent.clear()
    out["renamed"] = run("inbetween")
    out["renamed_sent"] = list(sent)
    out["renamed_heads"] = heads(other, other.animation_data.action, range(args["keys"][0], args["keys"][-1] + 1))
    other.animation_data.action = moved
    out["mapped"] = run("map_bones")
    out["mapped_rows"] = {e.joint: e.bone for e in other.data.kinetween_bones}
    sent.clear()
    out["remapped"] = run("inbetween")
    out["remapped_sent"] = list(sent)
    out["remapped_heads"] = heads(other, other.animation_data.action, range(args["keys"][0], args["keys"][-1] + 1))
    row = other.data.kinetween_bones.add()  # a row the add-on made before it took any armature
    row.joint, row.bone = "joint_Root", "rig:joint_Root"
    before = {a.name for a in bpy.data.actions}
    out["old_row"] = run("inbetween")
    out["old_row_made"] = sorted({a.name for a in bpy.data.actions} - before)
    other.data.kinetween_bones.clear()

    # Quaternion bones (as most rigs from elsewhere): the same key poses as quaternion keys.
    quat = import_clip()
    qkeys = quat.animation_data.action
    qkeys.name = "quaternion keys"
    for pb in quat.pose.bones:
        path = f'pose.bones["{pb.name}"].rotation_euler'
        curves = [fcs(qkeys).find(path, index=i) for i in range(3)]
        if all(c is None for c in curves):
            continue
        order = pb.rotation_mode
        values = {f: Euler([c.evaluate(f) if c else 0.0 for c in curves], order).to_quaternion() for f in args["keys"]}
        for c in curves:
            if c is not None:
                fcs(qkeys).remove(c)
        pb.rotation_mode = "QUATERNION"
        for f, q in values.items():
            pb.rotation_quaternion = q
            pb.keyframe_insert("rotation_quaternion", frame=f, group=pb.name)
    for fc in fcs(qkeys):
        for kp in [kp for kp in fc.keyframe_points if int(round(kp.co.x)) not in args["keys"]][::-1]:
            fc.keyframe_points.remove(kp)
    sent.clear()
    out["quaternion"] = run("inbetween")
    out["quaternion_sent"] = list(sent)
    out["quaternion_heads"] = heads(quat, quat.animation_data.action, range(args["keys"][0], args["keys"][-1] + 1))
    out["quaternion_paths"] = sorted({fc.data_path.rsplit(".", 1)[1] for fc in fcs(quat.animation_data.action)})

    # An unrelated rig, and a server that is not there.
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.object.armature_add()
    odd = bpy.context.active_object
    odd.animation_data_create()
    odd.animation_data.action = bpy.data.actions.new("odd")
    bpy.ops.object.mode_set(mode="POSE")
    for f in (1, 11):
        odd.pose.bones["Bone"].keyframe_insert("rotation_quaternion", frame=f)
    bpy.ops.object.mode_set(mode="OBJECT")
    before = {a.name for a in bpy.data.actions}
    out["unrelated"] = run("inbetween")
    out["unrelated_made"] = sorted({a.name for a in bpy.data.actions} - before)
    out["unrelated_action"] = odd.animation_data.action.name
    bpy.context.view_layer.objects.active = arm
    arm.animation_data.action = bpy.data.actions["keys"]
    s.address = args["dead_address"]
    out["stopped"] = run("inbetween")

    # Nothing answers: the add-on starts `kinetween serve` (when the command is found) and waits for it.
    prefs.auto_start, prefs.command = True, "/nonexistent/kinetween"
    out["no_command"] = run("connect")
    prefs.command = args["kinetween"]
    out["autostart"] = run("connect")
    out["autostart_address"], out["autostart_pids"] = s.address, kinetween_addon.client.started_pids()
    kinetween_addon.client.stop_servers()
    out["after_stop"] = kinetween_addon.client.started_pids()
except Exception:
    out["exception"] = traceback.format_exc()
with open(args["out"], "w") as f:
    json.dump(out, f)
'''


@pytest.fixture(scope="module")
def blender(server, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("addon")
    (tmp / "script.py").write_text(SCRIPT)
    return run_blender(tmp / "script.py", {"clip": str(CLIP), "keys": KEYS, "address": server,
                                           "dead_address": f"http://127.0.0.1:{free_port()}"}, tmp)


def api_heads(server, body):
    """The API's joint positions for ``body`` (sent again), in Blender's axes, and the joint names."""
    out = post(server, "/api/inbetween", body)
    motion = read_bvh_text(out["motions"][0]["bvh"])
    return to_blender(global_positions(motion)), list(motion.skeleton.names)


def worst_difference(heads: dict, api: np.ndarray, names, first: int, prefix: str = "") -> float:
    frames = sorted(heads, key=int)
    got = np.array([[heads[f][prefix + n] for n in names] for f in frames])
    return float(np.abs(got - api[[int(f) - first for f in frames]]).max())


def test_addon_installs_and_inbetweens_through_the_key_poses(blender, server):
    print(f"Blender {blender['blender']}")
    assert blender["enabled"]
    assert blender["inbetween"]["result"] == ["FINISHED"], blender["inbetween"]
    assert blender["another"]["result"] == ["FINISHED"], blender["another"]
    variants = blender["variants"]
    assert [v["seed"] for v in variants] == [0, 1, 2]
    assert [v["name"] for v in variants] == [f"keys kinetween seed {s}" for s in range(3)]
    sent = [s for s in blender["sent"] if s["path"] == "/api/inbetween"]
    assert [s["body"]["seed"] for s in sent] == [0, 1, 2]
    assert sent[0]["body"]["at"] == [0, 10, 20] and sent[0]["body"]["fps"] == 30
    # the add-on's Variety default is the library's sampling temperature
    assert all(abs(s["body"]["noise_scale"] - SampleConfig().noise_scale) < 1e-6 for s in sent)
    clip_fk = to_blender(global_positions(load_bvh(CLIP)))  # (T, J, 3), source frame k = Blender frame 1 + k
    names = list(load_bvh(CLIP).skeleton.names)
    for v, s in zip(variants, sent):
        assert v["users"] and v["frame_range"] == [KEYS[0], KEYS[-1]]
        api, api_names = api_heads(server, s["body"])
        err = worst_difference(v["heads"], api, api_names, KEYS[0])
        print(f"seed {v['seed']}: bone heads vs the API's positions {err:.2e} cm; key values {v['key_value_diff']:.1e}")
        assert err < 1e-3, f"seed {v['seed']}: bone heads differ from the API's output by {err:.2e} cm"
        assert v["key_value_diff"] == 0.0  # the key poses' own values, exactly
        for f in KEYS:
            got = np.array([v["heads"][str(f)][n] for n in names])
            assert np.abs(got - clip_fk[f - 1]).max() < 1e-3
    a, b = (np.array([[v["heads"][f][n] for n in names] for f in sorted(v["heads"], key=int)])
            for v in variants[:2])
    assert np.abs(a - b).max() > 1.0  # the variants differ (cm), between the keys


def test_key_between_model_frames_is_a_warning(blender):
    assert blender["off_grid"]["result"] == ["FINISHED"], blender["off_grid"]
    assert blender["off_grid_at"] == [0, 10, 20]
    assert "key poses at frames 42 are between the model's frames (1/15 s apart)" in blender["off_grid"]["status"]
    assert blender["off_grid_key_diff"] == 0.0


def test_operators_are_undo_steps(blender):
    assert blender["undo"] == {op: ["REGISTER", "UNDO"] for op in ("kinetween.inbetween", "kinetween.another_variant",
                                                                   "kinetween.stitch", "kinetween.map_bones",
                                                                   "kinetween.clear_bones")}


def test_stitch_selected_actions(blender, server):
    assert blender["stitch"]["result"] == ["FINISHED"], blender["stitch"]
    assert "transitions at frames 69-88" in blender["stitch"]["status"]
    heads = blender["stitch_heads"]
    assert len(heads) == 68 + 20 + 68
    full, names = blender["full_heads"], list(load_bvh(CLIP).skeleton.names)
    a = np.array([[heads[str(f)][n] for n in names] for f in range(1, 69)])
    b = np.array([[full[str(f)][n] for n in names] for f in range(1, 69)])
    assert np.abs(a - b).max() < 1e-3  # the first clip unchanged
    [sent] = [x["body"] for x in blender["stitch_sent"] if x["path"] == "/api/stitch"]
    assert (sent["transition"], len(sent["clips"])) == (20, 2)
    assert abs(sent["noise_scale"] - SampleConfig().noise_scale) < 1e-6
    motion = read_bvh_text(post(server, "/api/stitch", sent)["motion"]["bvh"])
    api = to_blender(global_positions(motion))
    assert worst_difference(heads, api, list(motion.skeleton.names), 1) < 1e-3


def test_renamed_rig_without_and_with_a_mapping(blender, server):
    """The model's skeleton under other names is another rig now: the server maps it from the names (no Bone
    mapping), and answers on its own bones; the Bone mapping filled by `kinetween map` gives the same answer."""
    assert blender["renamed"]["result"] == ["FINISHED"], blender["renamed"]
    [body] = [s["body"] for s in blender["renamed_sent"] if s["path"] == "/api/inbetween"]
    assert "map" not in body and "ROOT rig:joint_Root" in body["motion"] and "JOINT rig:Hips" in body["motion"]
    # the same key poses as the plain rig's, under the bones' own names
    assert body["motion"].replace("rig:", "") == blender["sent"][0]["body"]["motion"]
    api, api_names = api_heads(server, body)
    assert all(n.startswith("rig:") for n in api_names)
    assert worst_difference(blender["renamed_heads"], api, api_names, KEYS[0]) < 1e-3
    clip_fk, names = to_blender(global_positions(load_bvh(CLIP))), list(load_bvh(CLIP).skeleton.names)
    for f in KEYS:  # the key poses exact on every bone
        got = np.array([blender["renamed_heads"][str(f)]["rig:" + n] for n in names])
        assert np.abs(got - clip_fk[f - 1]).max() < 1e-3
    assert blender["mapped"]["status"] == "mapped 21 of 21 joints", blender["mapped"]
    assert blender["mapped_rows"]["Hips"] == "rig:Hips" and "joint_Root" not in blender["mapped_rows"]
    assert blender["remapped"]["result"] == ["FINISHED"], blender["remapped"]
    [body] = [s["body"] for s in blender["remapped_sent"] if s["path"] == "/api/inbetween"]
    assert body["map"]["format"] == "kinetween-rig-mapping" and body["map"]["body"]["Hips"] == ["rig:Hips"]
    assert worst_difference(blender["remapped_heads"], api, api_names, KEYS[0]) < 1e-3
    assert blender["old_row"]["status"] == "error: Bone mapping: row joint_Root is not a joint of the model's body " \
        "(Hips, Spine, Chest, Neck ...): press Fill bone mapping again, or clear the rows", blender["old_row"]
    assert blender["old_row_made"] == []


def test_quaternion_rig(blender, server):
    assert blender["quaternion"]["result"] == ["FINISHED"], blender["quaternion"]
    assert blender["quaternion_paths"] == ["location", "rotation_quaternion"]
    [body] = [s["body"] for s in blender["quaternion_sent"] if s["path"] == "/api/inbetween"]
    api, api_names = api_heads(server, body)
    assert worst_difference(blender["quaternion_heads"], api, api_names, KEYS[0]) < 1e-3


def test_bad_rig_and_stopped_server_are_reports(blender):
    message = blender["unrelated"]["status"]  # the report's one line
    assert message == "error: /api/inbetween: motion: not the model's skeleton, and it does not map onto the model's " \
        "body: left leg: no knee/shin joint found (candidates: Bone)", message
    assert blender["unrelated_made"] == [] and blender["unrelated_action"] == "odd"  # nothing made or changed
    stopped = blender["stopped"]["error"]
    assert "no kinetween server at http://127.0.0.1:" in stopped and "start one with `kinetween serve`" in stopped
    assert blender["stopped"]["status"].startswith("error: no kinetween server")


def test_server_started_when_none_answers(blender):
    missing = blender["no_command"]["error"]
    assert "the command '/nonexistent/kinetween' to start one was not found" in missing
    assert blender["autostart"]["result"] == ["FINISHED"], blender["autostart"]
    assert blender["autostart"]["status"].startswith("connected: kinetween ")
    [pid] = blender["autostart_pids"]
    assert blender["autostart_address"].startswith("http://127.0.0.1:") and blender["after_stop"] == []
    with pytest.raises(ProcessLookupError):  # stopped (and reaped) by the add-on
        os.kill(pid, 0)
