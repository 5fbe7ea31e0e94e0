"""Retargeting's mapping detection on rigs named by other tools and on real rigs: the name lists of Unreal, SMPL,
Blender and LaFAN on a built T-pose humanoid, left and right from the rest pose when names have none, the three
real rigs in ../shared/data when present (their mapping, round trip and floor), and the body's lower ankle on its
floor whatever the rig's hips."""

from __future__ import annotations

import numpy as np
import pytest

from kinetween.data.bvh import load_bvh
from kinetween.data.kinematics import global_positions
from kinetween.data.motion import Motion
from kinetween.data.retarget import body_to_rig, describe_mapping, detect_mapping, rig_to_body, standing_height
from kinetween.data.body import BODY_ANKLE_HEIGHT
from kinetween.data.skeleton import Skeleton
from rig_builders import SHARED, metres, z_up
from rig_builders import walk_fixture  # noqa: F401 (the fixture `walk`)


# ------------------------------------------------------------------------------ names and real rigs

def skeleton_of(rows) -> Skeleton:
    """(name, parent name or None, offset) rows -> a Skeleton with rotation channels (root with positions)."""
    names = [r[0] for r in rows]
    parents = [-1 if r[1] is None else names.index(r[1]) for r in rows]
    chans = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation") if p < 0 else
             ("Zrotation", "Xrotation", "Yrotation") for p in parents]
    return Skeleton(tuple(names), tuple(parents), np.array([r[2] for r in rows], dtype=float), tuple(chans))


def humanoid(names: dict, extra=()) -> Skeleton:
    """A T-pose humanoid (Y up, facing +Z, left +X) with the given names for the standard parts."""
    n = names
    rows = [(n["hips"], None, (0, 95, 0)), (n["spine"][0], n["hips"], (0, 10, 0))]
    for a, b in zip(n["spine"], n["spine"][1:]):
        rows.append((b, a, (0, 12, 0)))
    rows += [(n["neck"], n["spine"][-1], (0, 14, 0)), (n["head"], n["neck"], (0, 10, 0))]
    for s, x in (("l", 1), ("r", -1)):
        rows += [(n["collar"][s], n["spine"][-1], (x * 3, 12, 0)), (n["upperarm"][s], n["collar"][s], (x * 15, 0, 0)),
                 (n["forearm"][s], n["upperarm"][s], (x * 28, 0, 0)), (n["hand"][s], n["forearm"][s], (x * 25, 0, 0)),
                 (n["thigh"][s], n["hips"], (x * 9, -5, 0)), (n["knee"][s], n["thigh"][s], (0, -42, 0)),
                 (n["foot"][s], n["knee"][s], (0, -42, 0))]
        if n.get("toe"):
            rows.append((n["toe"][s], n["foot"][s], (0, -6, 12)))
    rows += [(name, parent, off) for name, parent, off in extra]
    return skeleton_of(rows)


def sided(fmt):
    return {"l": fmt.format(s="l", S="L", side="left", Side="Left"), "r": fmt.format(s="r", S="R", side="right",
                                                                                         Side="Right")}


UNREAL = dict(hips="pelvis", spine=["spine_01", "spine_02", "spine_03"], neck="neck_01", head="head",
              collar=sided("clavicle_{s}"), upperarm=sided("upperarm_{s}"), forearm=sided("lowerarm_{s}"),
              hand=sided("hand_{s}"), thigh=sided("thigh_{s}"), knee=sided("calf_{s}"), foot=sided("foot_{s}"),
              toe=sided("ball_{s}"))
SMPL = dict(hips="pelvis", spine=["spine1", "spine2", "spine3"], neck="neck", head="head",
            collar=sided("{side}_collar"), upperarm=sided("{side}_shoulder"), forearm=sided("{side}_elbow"),
            hand=sided("{side}_wrist"), thigh=sided("{side}_hip"), knee=sided("{side}_knee"),
            foot=sided("{side}_ankle"), toe=sided("{side}_foot"))
BLENDER = dict(hips="pelvis", spine=["spine", "spine.001", "spine.002"], neck="neck", head="head",
               collar=sided("shoulder.{S}"), upperarm=sided("upper_arm.{S}"), forearm=sided("forearm.{S}"),
               hand=sided("hand.{S}"), thigh=sided("thigh.{S}"), knee=sided("shin.{S}"), foot=sided("foot.{S}"),
               toe=sided("toe.{S}"))
LAFAN = dict(hips="Hips", spine=["Spine", "Spine1", "Spine2"], neck="Neck", head="Head",
             collar=sided("{Side}Shoulder"), upperarm=sided("{Side}Arm"), forearm=sided("{Side}ForeArm"),
             hand=sided("{Side}Hand"), thigh=sided("{Side}UpLeg"), knee=sided("{Side}Leg"), foot=sided("{Side}Foot"),
             toe=sided("{Side}Toe"))


@pytest.mark.parametrize("scheme", ["unreal", "smpl", "blender", "lafan"])
def test_name_lists(scheme):
    names = {"unreal": UNREAL, "smpl": SMPL, "blender": BLENDER, "lafan": LAFAN}[scheme]
    extra = ()
    if scheme == "unreal":
        extra = (("upperarm_twist_01_l", "upperarm_l", (10, 0, 0)), ("lowerarm_twist_01_r", "lowerarm_r", (-10, 0, 0)),
                 ("index_01_l", "hand_l", (6, 0, 0)))
    sk = humanoid(names, extra)
    g = detect_mapping(sk).groups
    assert g["Hips"] == (names["hips"],)
    for body, part in (("UpperArm", "upperarm"), ("LowerArm", "forearm"), ("Hand", "hand"), ("UpperLeg", "thigh"),
                       ("LowerLeg", "knee"), ("Foot", "foot"), ("Toes", "toe"), ("Shoulder", "collar")):
        for s in "LR":
            assert g[f"{body}_{s}"][0] == names[part][s.lower()], (body, s)
    assert g["Head"] == (names["head"],) and g["Neck"] == (names["neck"],)
    assert g["Spine"][0] == names["spine"][0] and g["Chest"][-1] == names["spine"][-1]
    if scheme == "unreal":
        assert g["UpperArm_L"] == ("upperarm_l", "upperarm_twist_01_l")
        assert g["LowerArm_R"] == ("lowerarm_r", "lowerarm_twist_01_r")
        assert detect_mapping(sk).unmapped == ("index_01_l",)


def test_sides_from_the_rest_pose_when_names_have_none():
    rows = [("root", None, (0, 95, 0)), ("spine", "root", (0, 20, 0)), ("neck", "spine", (0, 25, 0)),
            ("head", "neck", (0, 10, 0))]
    for tag, x in (("1", -1), ("2", 1)):  # a is on the character's right (facing +Z, left is +X)
        rows += [(f"arm_{tag}", "spine", (x * 18, 20, 0)), (f"forearm_{tag}", f"arm_{tag}", (x * 28, 0, 0)),
                 (f"thigh_{tag}", "root", (x * 9, -5, 0)), (f"knee_{tag}", f"thigh_{tag}", (0, -42, 0)),
                 (f"foot_{tag}", f"knee_{tag}", (0, -42, 0)), (f"toe_{tag}", f"foot_{tag}", (0, -5, 12))]
    m = detect_mapping(skeleton_of(rows))
    assert m.groups["LowerLeg_L"] == ("knee_2",) and m.groups["LowerArm_R"] == ("forearm_1",)
    assert any("left/right" in n for n in m.notes)


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data is not here")
@pytest.mark.parametrize("folder,expect", [
    ("cmu_salsa", {"Hips": ("hip",), "UpperLeg_L": ("lButtock", "lThigh"), "UpperArm_R": ("rShldr",),
                   "Shoulder_R": ("rCollar",), "Hand_L": ("lHand",), "Toes_L": None}),
    ("cmu_131", {"Hips": ("Hips",), "UpperLeg_L": ("LHipJoint", "LeftHip"), "UpperArm_L": ("LeftShoulder",),
                 "Shoulder_L": ("LeftCollar",), "Hand_R": ("RightWrist",), "Toes_R": ("RightToe",),
                 "Spine": ("lowerback", "Chest"), "Chest": ("Chest2", "lowerneck")}),
    ("reactidle", {"Hips": ("pelvis",), "Chest": ("spine.001",), "UpperArm_L": ("upper_arm.L",), "Hand_L": None,
                   "Toes_R": None, "Head": ("face",)}),
])
def test_real_rigs(folder, expect):
    files = sorted((SHARED / folder).glob("*.bvh"))
    if not files:
        pytest.skip(f"no BVH in {folder}")
    clip = load_bvh(files[0]).slice(0, 240)
    mapping = detect_mapping(clip.skeleton)
    for body, rig in expect.items():
        assert mapping.groups.get(body) == rig, body
    body, mask = rig_to_body(clip, mapping)
    names = body.skeleton.names
    assert mask[names.index("Hips")] and mask.sum() == sum(b in mapping.groups for b in names)
    back = body_to_rig(body, mapping, clip)
    err = np.abs(global_positions(back) - global_positions(clip)).max() / standing_height(clip.skeleton)
    assert err < 0.03  # spines of 3+ joints come back bent evenly; keys are made exact by at=
    hips = global_positions(body)[:, 1]
    assert 70 < np.median(hips[:, 1]) < 110  # the body stands at its own height, Y up, in centimetres
    assert abs(lowest_ankle(body) - BODY_ANKLE_HEIGHT) < 0.01  # on its floor (cmu_131's was 5-7 cm above it)
    text = describe_mapping(mapping, clip.skeleton)
    assert "unmapped" in text and "Y-up" in text


def lowest_ankle(body: Motion) -> float:
    """The body's lower ankle on the 5th percentile of the frames (cm)."""
    P = global_positions(body)
    feet = [body.skeleton.index("Foot_L"), body.skeleton.index("Foot_R")]
    return float(np.percentile(P[:, feet, 1].min(axis=1), 5))


def wide_hips(m: Motion, factor: float = 3.0) -> Motion:
    """The hip joints three times as far from the root (6.6 cm under it and 19 cm aside, against 2.2 and 6.5), the
    legs as long as they were: a rig that hangs its legs lower under its root than the body does (CMU's do)."""
    sk = m.skeleton
    legs = [sk.index("UpperLeg_L"), sk.index("UpperLeg_R")]
    off = sk.offsets.copy()
    off[legs] *= factor
    pos = m.local_positions.copy()
    pos[:, legs] *= factor
    return Motion(Skeleton(sk.names, sk.parents, off, sk.channels, sk.end_sites), m.fps, m.local_rotations, pos)


def test_the_body_stands_on_its_floor_whatever_the_rig_s_hips(walk):
    """The floor is measured on the body: a rig whose legs hang lower under its root still puts the body's lower
    ankle at BODY_ANKLE_HEIGHT (measured on the rig it was 4.4 cm above), and comes back within 0.1 cm."""
    for rig in (walk, wide_hips(walk), z_up(metres(wide_hips(walk)))):
        mapping = detect_mapping(rig.skeleton)
        body, _ = rig_to_body(rig, mapping)
        assert abs(lowest_ankle(body) - BODY_ANKLE_HEIGHT) < 0.01
        unit = 0.01 if np.abs(rig.skeleton.offsets).max() < 5 else 1.0
        back = body_to_rig(body, mapping, rig)
        assert np.linalg.norm(global_positions(back) - global_positions(rig), axis=-1).max() / unit < 0.1
    body, _ = rig_to_body(walk, detect_mapping(walk.skeleton))  # the training skeleton's proportions: as before,
    assert np.abs(global_positions(body) - global_positions(walk))[:, 1:].max() < 0.1  # its own floor
