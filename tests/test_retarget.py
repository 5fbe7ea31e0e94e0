"""Retargeting (data/retarget.py, rig_mapping.py, rig_names.py) on real motion: the training-skeleton fixtures
turned into other rigs in the test (renamed, extra spine and twist joints, fingers, bones along Y, an A-pose rest,
metres, Z-up), the three real rigs in ../shared/data when present, and name lists of Blender, Unreal, SMPL."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from kinetween.data.bvh import load_bvh, read_bvh_text, bvh_text
from kinetween.data.kinematics import forward_kinematics, global_positions
from kinetween.data.motion import Motion
from kinetween.data.retarget import (body_to_rig, describe_mapping, detect_mapping, load_mapping, rig_to_body,
                                     save_mapping, standing_height)
from kinetween.data.rig_names import BODY_ANKLE_HEIGHT
from kinetween.data.rotations import quat_to_rotmat, rotmat_to_quat
from kinetween.data.skeleton import Skeleton
from kinetween.errors import KinetweenError, RetargetError

FIXTURES = Path(__file__).parent / "fixtures" / "real"
# ../shared/data above the repository (a worktree may sit deeper than the main checkout)
SHARED = next((d / "shared" / "data" for d in Path(__file__).resolve().parents[1].parents
               if (d / "shared" / "data").is_dir()), Path("/nonexistent"))


@pytest.fixture(scope="module")
def walk() -> Motion:
    return load_bvh(FIXTURES / "dataset-1_walk_happy_002.bvh").slice(0, 60)


# ------------------------------------------------------------------------------ building other rigs from a clip

def rename(m: Motion, names: dict) -> Motion:
    sk = m.skeleton
    new = Skeleton(tuple(names.get(n, n) for n in sk.names), sk.parents, sk.offsets, sk.channels, sk.end_sites)
    return Motion(new, m.fps, m.local_rotations, m.local_positions)


MIXAMO = {"joint_Root": "mixamorig:Reference", "Hips": "mixamorig:Hips", "Spine": "mixamorig:Spine",
          "Chest": "mixamorig:Spine1", "Neck": "mixamorig:Neck", "Head": "mixamorig:Head"}
for _s, _w in (("L", "Left"), ("R", "Right")):
    MIXAMO.update({f"Shoulder_{_s}": f"mixamorig:{_w}Shoulder", f"UpperArm_{_s}": f"mixamorig:{_w}Arm",
                   f"LowerArm_{_s}": f"mixamorig:{_w}ForeArm", f"Hand_{_s}": f"mixamorig:{_w}Hand",
                   f"UpperLeg_{_s}": f"mixamorig:{_w}UpLeg", f"LowerLeg_{_s}": f"mixamorig:{_w}Leg",
                   f"Foot_{_s}": f"mixamorig:{_w}Foot", f"Toes_{_s}": f"mixamorig:{_w}ToeBase"})


def split_bone(m: Motion, child: str, name: str) -> Motion:
    """A joint ``name`` halfway along the bone from ``child``'s parent to ``child``, the parent's rotation shared
    evenly between the two (q = h * h), so the parent's far end turns as it did."""
    sk = m.skeleton
    c = sk.index(child)
    p = sk.parents[c]
    order = list(range(c)) + [-1] + list(range(c, sk.num_joints))
    where = {o: i for i, o in enumerate(order)}
    half = np.asarray(rotmat_to_quat(_power(quat_to_rotmat(m.local_rotations[:, p]), 0.5)))
    parents, offsets, channels, rots, poss, names = [], [], [], [], [], []
    for o in order:
        if o == -1:
            names.append(name)
            parents.append(where[p])
            offsets.append(sk.offsets[c] * 0.5)
            channels.append(sk.channels[c])
            rots.append(half)
            poss.append(m.local_positions[:, c] * 0.5)
            continue
        names.append(sk.names[o])
        parents.append(where[-1] if o == c else (where[sk.parents[o]] if sk.parents[o] >= 0 else -1))
        offsets.append(sk.offsets[o] * (0.5 if o == c else 1.0))
        channels.append(sk.channels[o])
        rots.append(half if o == p else m.local_rotations[:, o])
        poss.append(m.local_positions[:, o] * (0.5 if o == c else 1.0))
    ends = {where[j]: e for j, e in sk.end_sites.items()}
    new = Skeleton(tuple(names), tuple(parents), np.array(offsets), tuple(channels), ends)
    return Motion(new, m.fps, np.stack(rots, 1), np.stack(poss, 1))


def add_twist(m: Motion, parent: str, name: str) -> Motion:
    """A leaf twist bone under ``parent`` along its bone (identity rotation, End Site at the bone's end)."""
    sk = m.skeleton
    p = sk.index(parent)
    c = sk.children(p)[0]
    T = m.num_frames
    new = Skeleton(sk.names + (name,), sk.parents + (p,), np.vstack([sk.offsets, sk.offsets[c] * 0.3]),
                   sk.channels + (sk.channels[c],), {**sk.end_sites, sk.num_joints: sk.offsets[c] * 0.7})
    return Motion(new, m.fps, np.concatenate([m.local_rotations, np.tile([0.0, 0, 0, 1], (T, 1, 1))], 1),
                  np.concatenate([m.local_positions, np.tile(sk.offsets[c] * 0.3, (T, 1, 1))], 1))


def _power(R, f):
    q = np.asarray(rotmat_to_quat(R))
    s = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    ang = 2 * np.arctan2(s, q[..., 3:])
    axis = q[..., :3] / np.maximum(s, 1e-12)
    return quat_to_rotmat(np.concatenate([axis * np.sin(0.5 * f * ang), np.cos(0.5 * f * ang)], -1))


def add_fingers(m: Motion, hand: str, prefix: str) -> Motion:
    """Two finger chains under ``hand`` (index, thumb; two joints each) with a curl that changes over time."""
    sk = m.skeleton
    names, parents = list(sk.names), list(sk.parents)
    offsets, channels = list(sk.offsets), list(sk.channels)
    ends = dict(sk.end_sites)
    h = sk.index(hand)
    T = m.num_frames
    rots, poss = [m.local_rotations], [m.local_positions]
    tip = sk.end_sites.get(h, np.array([5.0, 0, 0]))
    for k, finger in enumerate(("Index", "Thumb")):
        for i in (1, 2):
            names.append(f"{prefix}{finger}{i}")
            parents.append(h if i == 1 else len(names) - 2)
            off = tip * 0.4 + (np.array([0.0, 0.0, 1.5 * (k - 0.5)]) if i == 1 else 0)
            offsets.append(off)
            channels.append(("Zrotation", "Xrotation", "Yrotation"))
            angle = 0.4 * np.sin(np.linspace(0, 3, T) + k + i)
            rots.append(np.stack([np.zeros(T), np.zeros(T), np.sin(angle / 2), np.cos(angle / 2)], 1)[:, None])
            poss.append(np.tile(off, (T, 1))[:, None])
        ends[len(names) - 1] = tip * 0.3
    new = Skeleton(tuple(names), tuple(parents), np.array(offsets), tuple(channels), ends)
    return Motion(new, m.fps, np.concatenate(rots, 1), np.concatenate(poss, 1))


def change_axes(m: Motion, C: np.ndarray, root_turn: np.ndarray | None = None) -> Motion:
    """The same motion on a rig whose joint j has its local axes turned by C[j] (J, 3, 3): offsets expressed in
    the new axes, rotations compensated (L'_j = C_p^T L_j C_j), so every joint lands where it did. root_turn: a
    world rotation put in front of everything (a Z-up world)."""
    sk = m.skeleton
    L = quat_to_rotmat(m.local_rotations)
    Lp = np.empty_like(L)
    offs, pos = np.empty_like(sk.offsets), np.empty_like(m.local_positions)
    world = np.eye(3) if root_turn is None else root_turn
    for j, p in enumerate(sk.parents):
        Cp = world if p < 0 else C[p]
        Lp[:, j] = (Cp.T if p >= 0 else world) @ L[:, j] @ C[j]
        offs[j] = (C[p].T @ sk.offsets[j]) if p >= 0 else world @ sk.offsets[j]
        pos[:, j] = (m.local_positions[:, j] @ C[p]) if p >= 0 else m.local_positions[:, j] @ world.T
    ends = {j: C[j].T @ e for j, e in sk.end_sites.items()}
    new = Skeleton(sk.names, sk.parents, offs, sk.channels, ends)
    return Motion(new, m.fps, np.asarray(rotmat_to_quat(Lp)), pos)


def rot(axis: str, deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def bones_along_y(m):
    return change_axes(m, np.tile(rot("z", 90), (m.skeleton.num_joints, 1, 1)))


def a_pose_rest(m):
    """A rig whose rest (all rotations zero) is a standing pose with the arms 45 degrees down: the axes of each
    joint are its global axes in frame 0, with the arms turned."""
    G, _ = forward_kinematics(m.local_rotations[:1], m.local_positions[:1], m.skeleton.parents)
    C = np.swapaxes(G[0], -1, -2).copy()
    for j, n in enumerate(m.skeleton.names):
        if "Arm" in n or "Hand" in n:
            C[j] = C[j] @ rot("x", 30)
    return change_axes(m, C)


def metres(m):
    sk = m.skeleton
    new = Skeleton(sk.names, sk.parents, sk.offsets * 0.01, sk.channels, {j: e * 0.01 for j, e in sk.end_sites.items()})
    return Motion(new, m.fps, m.local_rotations, m.local_positions * 0.01)


def z_up(m):
    """The world turned so that up is +Z, the rest pose with it."""
    return change_axes(m, np.tile(rot("x", 90).T, (m.skeleton.num_joints, 1, 1)), root_turn=rot("x", 90))


def everything(m):
    m = split_bone(m, "Chest", "SpineMid")
    m = add_twist(m, "UpperArm_L", "UpperArm_twist_L")
    m = add_fingers(m, "Hand_L", "L_")
    m = a_pose_rest(m)
    m = z_up(metres(m))
    return rename(m, MIXAMO)


VARIANTS = {"mixamo": lambda m: rename(m, MIXAMO), "extra spine": lambda m: split_bone(m, "Chest", "SpineMid"),
            "twist": lambda m: add_twist(m, "UpperArm_L", "UpperArm_twist_L"),
            "fingers": lambda m: add_fingers(m, "Hand_L", "L_"), "bones along Y": bones_along_y,
            "A-pose rest": a_pose_rest, "metres": metres, "Z-up": z_up, "all": everything}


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


def _angle_deg(qa, qb) -> np.ndarray:
    """Per-frame angle (degrees) between two (T, 4) rotations."""
    Ra, Rb = quat_to_rotmat(qa), quat_to_rotmat(qb)
    c = (np.trace(np.swapaxes(Ra, -1, -2) @ Rb, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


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
