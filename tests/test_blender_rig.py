"""The Blender add-on on a character that is not the model's skeleton, in real Blender (headless): a Mixamo-style
armature built by ``blender_rig_script.py`` (``mixamorig:`` names, rolls of its own, bones along the limbs, an
extra spine bone, forearm twist bones, two finger bones per hand, a prop bone as a second root, Euler and
quaternion bones, the object turned and moved), keyed with three poses of a fixture clip. The add-on sends every
bone under its own name, the server maps the rig onto the model's body, and the answer comes back on every bone.
Compared with the library's own ``api.inbetween_poses`` / ``api.stitch`` on the BVH the add-on sent (in this
process, the shipped model, the same seed). Skipped where Blender is missing; one server and one Blender run for
the file (about 20-30 s).
"""

from pathlib import Path

import numpy as np
import pytest
from blender_helpers import needs_blender, run_blender, serve_fixture  # noqa: F401

from kinetween.api import inbetween_poses, load_model, resample, stitch
from kinetween.config import SampleConfig
from kinetween.data.bvh import read_bvh_text
from kinetween.data.kinematics import forward_kinematics

HERE = Path(__file__).parent
CLIP = HERE / "fixtures" / "real" / "dataset-1_kick_normal_001.bvh"
KEYS = [1, 21, 41]  # Blender frames (30 fps): model frames 0, 10, 20
C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # Y-up -> Blender's Z-up: (x, y, z) -> (x, -z, y)

pytestmark = needs_blender


@pytest.fixture(scope="module")
def blender(server, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rig")
    return run_blender(HERE / "blender_rig_script.py", {"clip": str(CLIP), "keys": KEYS, "address": server}, tmp)


@pytest.fixture(scope="module")
def model():
    return load_model(None)


def config(body) -> SampleConfig:
    return SampleConfig.from_options(num_inference_steps=body["num_inference_steps"], noise_scale=body["noise_scale"])


def library_frames(motion, rest: dict) -> dict:
    """{frame index: {joint: (head, tail or None, world rotation of the bone)}} of a motion on the rig, in
    Blender's world axes: heads from FK, leaf tails from the End Sites, and each bone's world rotation as the
    add-on makes it (the BVH's rest-to-pose rotation times the bone's own rest rotation, roll included)."""
    sk = motion.skeleton
    G, P = forward_kinematics(motion.local_rotations, motion.local_positions, sk.parents)
    out = {}
    for k in range(motion.num_frames):
        out[k] = {}
        for j, n in enumerate(sk.names):
            if n not in rest:
                continue
            tail = C @ (P[k, j] + G[k, j] @ sk.end_sites[j]) if j in sk.end_sites else None
            out[k][n] = (C @ P[k, j], tail, C @ G[k, j] @ C.T @ rest[n])
    return out


def compare(blender_frames: dict, library: dict, first: int, frames=None) -> tuple:
    """Largest (head, tail, rotation) differences between Blender's bones and the library's joints (library frame
    = Blender frame - ``first``, or the index of the frame in ``frames``)."""
    head = tail = rot = 0.0
    for f, bones in blender_frames.items():
        lib = library[int(f) - first if frames is None else frames.index(int(f))]
        assert set(bones) == set(lib), sorted(set(bones) ^ set(lib))
        for n, (h, t, m) in bones.items():
            lh, lt, lr = lib[n]
            head = max(head, np.abs(np.array(h) - lh).max())
            if lt is not None:
                tail = max(tail, np.abs(np.array(t) - lt).max())
            rot = max(rot, np.abs(np.array(m)[:3, :3] - lr).max())
    return head, tail, rot


def rest_rotations(blender) -> dict:
    return {n: np.array(m)[:3, :3] / np.linalg.norm(np.array(m)[:3, 0]) for n, m in blender["rest"].items()}


def test_rig_has_its_own_names_rolls_and_extra_bones(blender):
    print(f"Blender {blender['blender']}")
    bones = set(blender["rest"])
    assert len(bones) == 29 and {"prop", "mixamorig:Spine1", "mixamorig:LeftForeArmTwist",
                                 "mixamorig:LeftHandIndex2", "mixamorig:RightHandIndex1"} <= bones
    rolls = np.degrees(list(blender["rolls"].values()))
    assert len({round(r) for r in rolls}) > 20  # rolls of its own, not the importer's


def test_inbetween_on_the_rig_keeps_every_key_pose_on_every_bone(blender):
    assert blender["inbetween"]["result"] == ["FINISHED"], blender["inbetween"]
    [sent] = [s["body"] for s in blender["inbetween_sent"] if s["path"] == "/api/inbetween"]
    assert "map" not in sent and sent["at"] == [0, 10, 20]  # the server found the mapping from the names
    keys = read_bvh_text(sent["motion"])
    # every bone under its own name, and a joint above the two root bones
    assert list(keys.skeleton.names)[:3] == ["kinetween_root", "mixamorig:Hips", "mixamorig:Spine"]
    assert keys.skeleton.num_joints == 30
    assert blender["paths"] == ["location", "rotation_euler", "rotation_quaternion"]
    # the hips (the one bone the answer moves from its rest place) and the prop (keyed in location)
    assert blender["location_bones"] == ["mixamorig:Hips", "prop"]
    # the key poses sent are the rig's as Blender shows them (heads, leaf tails, bone rotations with their rolls)
    head, tail, rot = compare(blender["keyed"], dict(enumerate(library_frames(keys, rest_rotations(blender)).values())),
                              0, frames=KEYS)
    print(f"key poses sent vs Blender's: heads {head:.1e}, tails {tail:.1e}, rotations {rot:.1e}")
    assert head < 1e-3 and tail < 1e-3 and rot < 1e-4
    worst = [0.0, 0.0, 0.0]
    for f in KEYS:
        for n, (h, t, m) in blender["keyed"][str(f)].items():
            gh, gt, gm = blender["heads"][str(f)][n]
            for i, (a, b) in enumerate(((h, gh), (t, gt), (m, gm))):
                worst[i] = max(worst[i], float(np.abs(np.array(a) - np.array(b)).max()))
    print(f"key poses on the rig's 29 bones: heads {worst[0]:.1e}, tails {worst[1]:.1e}, matrices {worst[2]:.1e}")
    assert max(worst) < 1e-3


def test_inbetween_frames_are_the_librarys_on_that_rig(blender, model):
    [sent] = [s["body"] for s in blender["inbetween_sent"] if s["path"] == "/api/inbetween"]
    keys = read_bvh_text(sent["motion"])
    [motion] = inbetween_poses(model, keys, sent["at"], length=sent["length"], num_samples=1, seed=sent["seed"],
                               config=config(sent))
    motion = resample(motion, sent["fps"], "fps")
    assert motion.skeleton.names == keys.skeleton.names  # the answer is on the rig
    library = library_frames(motion, rest_rotations(blender))
    head, tail, rot = compare(blender["heads"], library, KEYS[0])
    print(f"in-betweens vs api.inbetween_poses: heads {head:.1e}, tails {tail:.1e}, rotations {rot:.1e}")
    assert head < 1e-3 and tail < 1e-3 and rot < 1e-4
    # the fingers and the twist bones move between the keys (interpolated on the rig, not frozen)
    finger = [blender["heads"][str(f)]["mixamorig:LeftHandIndex2"][1] for f in range(KEYS[0], KEYS[-1] + 1)]
    assert np.ptp(np.array(finger), axis=0).max() > 1.0


def test_a_rigify_style_rig_too(blender, model):
    """``spine`` ... ``spine.003``, ``thigh.L``, ``f_index.01.L`` under a static ``root``, keyed in rotation only:
    mapped by the server, the hips' bone (``spine``) gets the location keys, every key pose exact, the frames the
    library's."""
    assert blender["rigify"]["result"] == ["FINISHED"], blender["rigify"]
    [sent] = [s["body"] for s in blender["rigify_sent"] if s["path"] == "/api/inbetween"]
    keys = read_bvh_text(sent["motion"])
    assert "map" not in sent and keys.skeleton.names[:3] == ("root", "spine", "spine.001")
    assert blender["rigify_location_bones"] == ["spine"]  # keyed in rotation only: the bone the answer moves
    rest = {n: np.array(m)[:3, :3] for n, m in blender["rigify_rest"].items()}
    exact = max(np.abs(np.array(blender["rigify_keyed"][str(f)][n][0]) - blender["rigify_heads"][str(f)][n][0]).max()
                for f in KEYS for n in rest)
    assert exact == 0.0
    [motion] = inbetween_poses(model, keys, sent["at"], length=sent["length"], num_samples=1, seed=sent["seed"],
                               config=config(sent))
    head, tail, rot = compare(blender["rigify_heads"], library_frames(resample(motion, sent["fps"], "fps"), rest),
                              KEYS[0])
    print(f"Rigify-style rig vs api.inbetween_poses: heads {head:.1e}, tails {tail:.1e}, rotations {rot:.1e}")
    assert head < 1e-3 and tail < 1e-3 and rot < 1e-4


def test_bone_mapping_is_the_map_sent(blender):
    rows = blender["rows"]
    assert blender["fill"]["status"].startswith("mapped 21 of 21 joints"), blender["fill"]
    assert rows["Hips"] == "mixamorig:Hips" and rows["UpperLeg_L"] == "mixamorig:LeftUpLeg"
    assert "mixamorig:LeftForeArmTwist" in rows["LowerArm_L"] and "Index" not in "".join(rows.values())
    assert blender["mapped"]["result"] == ["FINISHED"], blender["mapped"]
    [sent] = [s["body"] for s in blender["mapped_sent"] if s["path"] == "/api/inbetween"]
    assert sent["map"]["body"]["Hips"] == ["mixamorig:Hips"] and len(sent["map"]["rig_joints"]) == 30
    detected = {int(f) - KEYS[0]: {n: (np.array(h), np.array(t), np.array(m)[:3, :3]) for n, (h, t, m) in b.items()}
                for f, b in blender["heads"].items()}
    head, tail, rot = compare(blender["mapped_heads"], detected, KEYS[0])
    assert max(head, tail, rot) < 1e-6  # the detected mapping, given: the same answer


def test_names_the_detection_does_not_know_need_the_mapping(blender, model):
    refused = blender["plain_refused"]["status"]
    assert refused.startswith("error: /api/inbetween: motion: not the model's skeleton, and it does not map onto "
                              "the model's body: "), refused
    assert blender["plain_refused_made"] == []
    fill = blender["plain_fill"]  # Fill bone mapping: the reason, and a row per body joint to fill by hand
    assert fill["result"] == ["FINISHED"] and fill["status"].startswith("kinetween map: left leg: no knee/shin joint "
                                                                       "found (candidates: kinetween_root, b00, "), fill
    assert "fill the rows by hand (mapped 0 of 21 joints; no bone for: Hips, Spine," in fill["status"]
    assert list(blender["plain_rows"]) == list(blender["rows"]) and set(blender["plain_rows"].values()) == {""}
    assert blender["plain"]["result"] == ["FINISHED"], blender["plain"]
    [sent] = [s["body"] for s in blender["plain_sent"] if s["path"] == "/api/inbetween"]
    keys = read_bvh_text(sent["motion"])
    [motion] = inbetween_poses(model, keys, sent["at"], length=sent["length"], num_samples=1, seed=sent["seed"],
                               config=config(sent), map=sent["map"])
    rename = blender["plain_rename"]
    rest = {rename[n]: r for n, r in rest_rotations(blender).items()}
    head, tail, rot = compare(blender["plain_heads"], library_frames(resample(motion, sent["fps"], "fps"), rest),
                              KEYS[0])
    assert head < 1e-3 and tail < 1e-3 and rot < 1e-4


def test_stitch_two_actions_of_the_rig(blender, model):
    assert blender["stitch"]["result"] == ["FINISHED"], blender["stitch"]
    assert "transitions at frames 31-46" in blender["stitch"]["status"]
    [sent] = [s["body"] for s in blender["stitch_sent"] if s["path"] == "/api/stitch"]
    clips = [read_bvh_text(c["motion"]) for c in sent["clips"]]
    assert [c.num_frames for c in clips] == [30, 30] and "map" not in sent
    heads = blender["stitch_heads"]
    assert len(heads) == 30 + 16 + 30
    first = blender["stitch_inputs"]["first"]
    worst = max(np.abs(np.array(first[str(f)][n][0]) - heads[str(f)][n][0]).max() for f in range(1, 31)
                for n in first[str(f)])
    assert worst < 1e-3  # the first action unchanged, every bone
    second = blender["stitch_inputs"]["second"]  # the second one moved as a whole (distances between bones kept)

    def distances(frame):
        h = np.array([frame[n][0] for n in sorted(frame)])
        return np.linalg.norm(h[:, None] - h[None], axis=-1)

    moved = max(np.abs(distances(heads[str(f + 46)]) - distances(second[str(f)])).max() for f in range(1, 31))
    print(f"stitch: first action {worst:.1e}, second one's shape {moved:.1e}")
    assert moved < 1e-3
    out = stitch(model, clips, transition=sent["transition"], seed=sent["seed"], config=config(sent))
    head, tail, rot = compare(heads, library_frames(out, rest_rotations(blender)), 1)
    print(f"stitch vs api.stitch: heads {head:.1e}, tails {tail:.1e}, rotations {rot:.1e}")
    assert head < 1e-3 and tail < 1e-3 and rot < 1e-4


def test_a_rig_without_legs_is_one_line_naming_what_is_missing(blender):
    status = blender["nolegs"]["status"]
    assert status.startswith("error: /api/inbetween: motion: not the model's skeleton, and it does not map onto the "
                             "model's body: left leg: no knee/shin joint found (candidates: "), status
    assert "\n" not in status
    assert blender["nolegs_made"] == [] and blender["nolegs_action"] == "no legs keys"  # nothing changed
