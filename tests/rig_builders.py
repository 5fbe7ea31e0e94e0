"""Other rigs built from a clip of the training skeleton, for the retargeting tests (test_retarget.py,
test_retarget_rigs.py, test_rig_conventions.py, test_on_rig.py, test_editor_rig.py and others, mostly through
test_retarget.py's names) and benchmarks/disguised_rigs.py: renamed (Mixamo), an extra spine joint, a twist bone,
fingers, bones along Y, an A-pose rest, metres, Z-up and all at once (``VARIANTS``); where the sample clips and
../shared/data are; the ``walk`` fixture (60 frames of the sample walk); the angle between two rotations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinetween.data.bvh import load_bvh
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion
from kinetween.data.rotations import quat_to_rotmat, rotmat_to_quat
from kinetween.data.skeleton import Skeleton

FIXTURES = Path(__file__).parent / "fixtures" / "real"
# ../shared/data above the repository (a worktree may sit deeper than the main checkout)
SHARED = next((d / "shared" / "data" for d in Path(__file__).resolve().parents[1].parents
               if (d / "shared" / "data").is_dir()), Path("/nonexistent"))


@pytest.fixture(scope="module", name="walk")
def walk_fixture() -> Motion:
    """The first 60 frames of the sample walk (the training skeleton)."""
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


def _angle_deg(qa, qb) -> np.ndarray:
    """Per-frame angle (degrees) between two (T, 4) rotations."""
    Ra, Rb = quat_to_rotmat(qa), quat_to_rotmat(qb)
    c = (np.trace(np.swapaxes(Ra, -1, -2) @ Rb, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))
