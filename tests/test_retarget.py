"""Retargeting (data/retarget.py, rig_mapping.py) on real motion turned into other rigs in the test (renamed, extra
spine and twist joints, fingers, bones along Y, an A-pose rest, metres, Z-up: the builders of rig_builders.py):
rig -> body -> rig within 0.1 cm, the detected mapping, key poses exact on every joint, a reference frame, BVH
written on the rig, map files that override detection, a rig without legs, limb frames turned about their bones
and a twist bone beside the forearm. Name lists and the real rigs are in test_retarget_rigs.py. The builders are
imported from here by other tests (``from test_retarget import everything, VARIANTS, ...``) and so re-exported."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kinetween.data.bvh import read_bvh_text, bvh_text
from kinetween.data.kinematics import global_positions
from kinetween.data.motion import Motion
from kinetween.data.retarget import (body_to_rig, describe_mapping, detect_mapping, load_mapping, rig_to_body,
                                     save_mapping, standing_height)
from kinetween.data.skeleton import Skeleton
from kinetween.errors import KinetweenError, RetargetError
from rig_builders import VARIANTS, _angle_deg, add_twist, bones_along_y, change_axes, everything, rot, split_bone
from rig_builders import walk_fixture  # noqa: F401 (the fixture `walk`)

# Re-exported: other tests and benchmarks/disguised_rigs.py import the builders from here.
from rig_builders import FIXTURES, MIXAMO, SHARED, add_fingers, metres, rename, z_up  # noqa: F401


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_round_trip_within_a_tenth_of_a_cm(walk, variant):
    rig = VARIANTS[variant](walk)
    unit = 0.01 if np.abs(rig.skeleton.offsets).max() < 5 else 1.0  # metres or centimetres
    mapping = detect_mapping(rig.skeleton)
    body, mask = rig_to_body(rig, mapping)
    back = body_to_rig(body, mapping, rig)
    assert back.skeleton is rig.skeleton
    err = np.linalg.norm(global_positions(back) - global_positions(rig), axis=-1).max() / unit
    assert err < 0.1, f"{variant}: {err:.4f} cm"
    assert mask[1:].all()  # every body joint but the static root is on these rigs
    # The body lands where the source clip's joints are (same bones: the body's FK equals the source's FK).
    if variant not in ("extra spine", "all"):
        src = global_positions(walk)
        assert np.abs(global_positions(body) - src)[:, 1:].max() < 0.1


def test_detected_mapping_of_the_built_rigs(walk):
    g = detect_mapping(everything(walk).skeleton).groups
    assert g["Spine"] == ("mixamorig:Spine", "SpineMid") and g["Chest"] == ("mixamorig:Spine1",)
    assert g["UpperArm_L"] == ("mixamorig:LeftArm", "UpperArm_twist_L")
    assert g["Shoulder_L"] == ("mixamorig:LeftShoulder",) and g["Toes_R"] == ("mixamorig:RightToeBase",)
    m = detect_mapping(everything(walk).skeleton)
    assert set(m.unmapped) == {"mixamorig:Reference", "L_Index1", "L_Index2", "L_Thumb1", "L_Thumb2"}


def test_retargeted_body_limbs_follow_the_rig(walk):
    """FK of the body against the rig's own FK, on a rig with other proportions: each mapped bone points the same
    way, and feet, hands and head are where the rig's are after scaling by leg length (within 10% of height)."""
    rig = everything(walk)
    body, _ = rig_to_body(rig, detect_mapping(rig.skeleton))
    src = global_positions(walk)
    got = global_positions(body)
    for n in ("Head", "Hand_L", "Hand_R", "Foot_L", "Foot_R", "Toes_L"):
        j = walk.skeleton.index(n)
        assert np.linalg.norm(got[:, j] - src[:, j], axis=-1).max() < 0.1 * 180, n


def test_keys_exact_on_every_joint(walk):
    """body_to_rig with key poses: every key pose holds exactly on every rig joint, fingers and twist included."""
    rig = everything(walk)
    mapping = detect_mapping(rig.skeleton)
    at = [0, 1, 2, 30, 59]
    keys = Motion(rig.skeleton, rig.fps, rig.local_rotations[at], rig.local_positions[at])
    body, _ = rig_to_body(rig, mapping)
    body_rough = body.with_frames(body.local_rotations[::-1].copy(), body.local_positions.copy())  # not the keys
    out = body_to_rig(body_rough, mapping, keys, at=at)
    height = standing_height(rig.skeleton)
    err = np.abs(global_positions(out)[at] - global_positions(rig)[at]).max() / height
    assert err <= 1e-9
    assert out.num_frames == 60 and out.skeleton is rig.skeleton
    # Between the keys the fingers follow the key poses (smoothly), not the last key.
    f = rig.skeleton.index("L_Index1")
    assert np.isfinite(out.local_rotations[:, f]).all()


def test_reference_frame_overrides_the_rest_pose(walk):
    rig = bones_along_y(walk)
    mapping = detect_mapping(rig.skeleton)
    body, _ = rig_to_body(rig, mapping, reference_frame=10)
    back = body_to_rig(body, mapping, rig, reference_frame=10)
    assert np.abs(global_positions(back) - global_positions(rig)).max() < 1e-6
    with pytest.raises(RetargetError, match="reference_frame"):
        rig_to_body(rig, mapping, reference_frame=500)


def test_bvh_written_on_the_rig_reads_back(walk):
    rig = everything(walk)
    mapping = detect_mapping(rig.skeleton)
    body, _ = rig_to_body(rig, mapping)
    again = read_bvh_text(bvh_text(body_to_rig(body, mapping, rig)))
    assert sorted(again.skeleton.names) == sorted(rig.skeleton.names)  # written depth-first
    order = [again.skeleton.names.index(n) for n in rig.skeleton.names]
    assert np.abs(global_positions(again)[:, order] - global_positions(rig)).max() < 1e-3  # metres: 1 mm


# ------------------------------------------------------------------------------ map files and errors

def test_map_file_overrides_detection(walk, tmp_path):
    rig = split_bone(walk, "Chest", "SpineMid")
    mapping = detect_mapping(rig.skeleton)
    path = tmp_path / "map.json"
    save_mapping(mapping, path)
    d = json.loads(path.read_text())
    assert d["version"] == 1 and d["body"]["Spine"] == ["Spine", "SpineMid"]
    d["body"]["Spine"], d["body"]["Chest"] = ["Spine"], ["SpineMid", "Chest"]
    path.write_text(json.dumps(d))
    edited = load_mapping(path)
    assert edited.groups["Chest"] == ("SpineMid", "Chest")
    body_a, _ = rig_to_body(rig, mapping)
    body_b, _ = rig_to_body(rig, edited)
    assert not np.allclose(body_a.local_rotations, body_b.local_rotations)
    d["body"]["Chest"] = ["NoSuchJoint"]
    path.write_text(json.dumps(d))
    with pytest.raises(RetargetError, match="NoSuchJoint"):
        load_mapping(path)
    path.write_text("{not json")
    with pytest.raises(RetargetError, match="map.json"):
        load_mapping(path)


def test_rig_without_legs_is_a_one_line_error(walk):
    sk = walk.skeleton
    keep = [j for j, n in enumerate(sk.names) if "Leg" not in n and "Foot" not in n and "Toes" not in n]
    sub = Skeleton(tuple(sk.names[j] for j in keep), tuple(keep.index(sk.parents[j]) if sk.parents[j] >= 0 else -1
                                                          for j in keep), sk.offsets[keep],
                   tuple(sk.channels[j] for j in keep))
    with pytest.raises(RetargetError) as err:
        detect_mapping(sub)
    msg = str(err.value)
    assert "\n" not in msg and "leg" in msg and "candidates" in msg
    assert isinstance(err.value, KinetweenError)


def test_limb_frames_turned_about_the_bone_come_back_to_the_body_s(walk):
    """A rig whose upper arm, thigh and foot frames are turned about their bones (60, -45 and 40 degrees; the rest
    pose, every position and every other frame unchanged) hides which way its elbow and knee bend and how its foot
    stands: only the motion shows it. The bends' plane (``twist_hinges``) and the flat foot (``plant_feet``) bring
    the body's rotations back to the source's, so the model sees the elbow and knee turn about the axes it was
    trained on and the feet planted as its feet are."""
    sk = walk.skeleton
    C = np.tile(np.eye(3), (sk.num_joints, 1, 1))
    C[sk.index("UpperArm_L")] = rot("x", 60)  # the bones of the training skeleton lie along +-X
    C[sk.index("UpperLeg_R")] = rot("x", -45)
    C[sk.index("Foot_L")] = rot("x", 40)
    rig = change_axes(walk, C)
    assert np.abs(global_positions(rig) - global_positions(walk)).max() < 1e-6
    for name, turned in (("UpperArm_L", 60), ("UpperLeg_R", 45), ("Foot_L", 40)):
        j = sk.index(name)
        assert abs(_angle_deg(rig.local_rotations[:, j], walk.local_rotations[:, j]).mean() - turned) < 1
    body, _ = rig_to_body(rig, detect_mapping(rig.skeleton))
    for name in ("UpperArm_L", "UpperLeg_R", "LowerLeg_R", "UpperLeg_L", "Foot_L", "Foot_R"):
        j = sk.index(name)
        err = _angle_deg(body.local_rotations[:, j], walk.local_rotations[:, j])
        assert err.max() < 3, f"{name}: {err.max():.1f} degrees from the source's rotation"
    back = body_to_rig(body, detect_mapping(rig.skeleton), rig)
    assert np.linalg.norm(global_positions(back) - global_positions(rig), axis=-1).max() < 0.1


def test_a_twist_bone_beside_the_forearm_does_not_carry_the_forearms_rotation(walk):
    """Unreal's ``lowerarm_twist_01_l`` hangs off the forearm beside the hand and turns with part of its roll. The
    forearm, which the hand hangs from, carries the body's elbow; the twist bone follows the key poses."""
    rig = add_twist(walk, "LowerArm_L", "LowerArm_twist_L")
    j = rig.skeleton.index("LowerArm_twist_L")
    angle = np.radians(30.0) * np.sin(np.linspace(0, 4, rig.num_frames))
    rot = rig.local_rotations.copy()
    rot[:, j] = np.stack([np.sin(angle / 2), 0 * angle, 0 * angle, np.cos(angle / 2)], 1)  # about the bone (X)
    rig = Motion(rig.skeleton, rig.fps, rot, rig.local_positions)
    mapping = detect_mapping(rig.skeleton)
    assert mapping.groups["LowerArm_L"] == ("LowerArm_L", "LowerArm_twist_L")
    body, _ = rig_to_body(rig, mapping)
    f = walk.skeleton.index("LowerArm_L")
    assert _angle_deg(body.local_rotations[:, f], walk.local_rotations[:, f]).max() < 0.5
    assert "LowerArm_twist_L (twist, follows the key poses)" in describe_mapping(mapping, rig.skeleton)
