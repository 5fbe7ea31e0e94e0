"""What retargeting between a rig and the model's body computes once per clip (``retarget.py`` uses it): the
body (the training skeleton with its reference pose) and the plan.

Rest pose and bone axes: rotations travel as changes from a reference pose common to both skeletons. Each rig's
reference is its rest pose (zero rotations; or a frame of a clip, ``reference=``) with every mapped bone turned to
point where the body's reference bone points (the body's reference is a standing pose, ``BODY_STANDING_POSE``), the
twist about the bone fixed by the character's forward (or left) direction. With W the rotation from the rig's world
axes to the body's (up axis and facing from the rest pose: a Z-up rig turns Y-up), a body joint's global rotation is

    G_body(t) = W · G_rig(t) · M,   M = G_rig_rest⁻¹ · W⁻¹ · A⁻¹ · G_body_ref

(A: the alignment of the rig's rest bone onto the body's reference bone), which is G_rig · G_rig_ref⁻¹ · G_body_ref
written in one world; it is exactly invertible, so the driver joints come back exactly. Positions: the root's
world position is scaled by the ratio of the leg lengths (body / rig), so units (metres, centimetres, CMU units)
need no setting; every other body bone keeps the body's length.

Then M is calibrated from the clip's own motion, where the rest pose says nothing: the elbows' and knees' bend
planes and the planted feet (``limb_calibration``), and the collars, toes and feet never planted, fitted to the
training data's mean pose (``mean_pose_fit``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from kinetween.data.body import BODY_AIMS, BODY_JOINTS, BODY_STANDING_POSE
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.limb_calibration import calibrate_limbs
from kinetween.data.mean_pose_fit import MEAN_FIT_JOINTS, fit_to_mean_pose, mean_fit_rig_joints
from kinetween.data.motion import Motion
from kinetween.data.reference_pose import body_frames, bone_frame, leg_length, t_pose_direction, turn_onto, world_up
from kinetween.data.rig_mapping import RigMapping, _chain, check_mapping
from kinetween.data.skeleton import Skeleton
from kinetween.errors import RetargetError


# ----------------------------------------------------------------------------------------------- the body

@dataclass(frozen=True, eq=False)
class Body:
    """The model's skeleton with its per-joint translations (B, 3) and its reference pose (B, 4) local XYZW."""

    skeleton: Skeleton
    local_positions: np.ndarray
    reference_rotations: np.ndarray

    @property
    def trajectory_joint(self) -> int:
        return self.skeleton.index("Hips")


def make_body(skeleton: Skeleton, local_positions=None) -> Body:
    """The body of a model (``model.skeleton``, ``model.layout.local_positions``)."""
    if tuple(skeleton.names) != BODY_JOINTS:
        raise RetargetError(f"body: retargeting needs the training skeleton ({', '.join(BODY_JOINTS[:4])}, ...), "
                            f"got {', '.join(skeleton.names[:4])}, ...")
    pos = skeleton.offsets if local_positions is None else np.asarray(local_positions, dtype=np.float64)
    return Body(skeleton, pos, np.asarray(BODY_STANDING_POSE, dtype=np.float64) /
                np.linalg.norm(BODY_STANDING_POSE, axis=1, keepdims=True))


@lru_cache(maxsize=1)
def default_body() -> Body:
    """The training body from a bundled clip (the model's body when no model is at hand)."""
    from kinetween.data.bvh import load_bvh

    clip = load_bvh(Path(__file__).resolve().parent.parent / "assets" / "clips" / "dataset-1_walk_happy_002.bvh")
    return make_body(clip.skeleton, clip.local_positions.mean(axis=0))


def body_of_model(model) -> Body:
    return make_body(model.skeleton, model.layout.local_positions)


# ----------------------------------------------------------------------------------------------- the plan


@dataclass(frozen=True, eq=False)
class _Plan:
    drivers: np.ndarray  # (B,) rig joint carrying each body joint's rotation, -1 where absent
    chains: dict  # body joint index -> [rig joints of its chain, driver last]
    W: np.ndarray  # (3, 3) rig world -> body world
    scale: float  # rig units -> body units (ratio of leg lengths)
    M: np.ndarray  # (B, 3, 3) G_body = W @ G_rig[driver] @ M
    ref_globals: np.ndarray  # (J, 3, 3) the rig's rest (or reference frame) global rotations
    rig_root: int  # the rig joint placed at the body's hips
    up: np.ndarray  # the rig's up axis
    spread: frozenset  # body joints whose chain shares their rotation (spine, chest, neck)
    feet: tuple  # body indices of the feet

    @property
    def mask(self) -> np.ndarray:
        return self.drivers >= 0


def _plan(skeleton: Skeleton, mapping: RigMapping, body: Body, reference, frames: Motion | None = None) -> _Plan:
    """Everything rig <-> body needs that does not change with the frame. ``reference``: None (the rest pose) or
    ((J, 4) local rotations, (J, 3) local translations) of the rig's reference pose; ``frames``: a motion on the
    rig, for the up axis when the rest pose is not a standing pose."""
    check_mapping(mapping, skeleton)
    J, B = skeleton.num_joints, body.skeleton.num_joints
    if reference is None:
        ref_rot, ref_pos = np.tile([0.0, 0.0, 0.0, 1.0], (J, 1)), skeleton.offsets
    else:
        ref_rot, ref_pos = reference
    G, P = forward_kinematics(np.asarray(ref_rot, dtype=np.float64), np.asarray(ref_pos, dtype=np.float64),
                              skeleton.parents)
    Gb, Pb = forward_kinematics(body.reference_rotations, body.local_positions, body.skeleton.parents)
    bidx = {n: i for i, n in enumerate(body.skeleton.names)}
    chains, drivers, starts = {}, np.full(B, -1), np.full(B, -1)
    for b, g in mapping.body:
        ch = _chain(skeleton, g)
        chains[bidx[b]], drivers[bidx[b]], starts[bidx[b]] = ch, ch[-1], ch[0]
    d = lambda b: int(drivers[bidx[b]])  # noqa: E731
    bi = lambda b: bidx[b]  # noqa: E731
    cl, cr = starts[bidx["Shoulder_L"]], starts[bidx["Shoulder_R"]]
    apart = cl >= 0 and cr >= 0 and np.linalg.norm(P[cl] - P[cr]) > 0.05 * np.linalg.norm(P[d("Head")] - P[d("Hips")])
    shoulder = "Shoulder" if apart else "UpperArm"
    rig_trunk = body_frames(P, lambda b: int(starts[bidx[b]] if b.startswith("Shoulder") else drivers[bidx[b]]),
                            shoulder)
    trunk = body_frames(Pb, lambda b: bidx[b], shoulder)
    up = world_up(skeleton, P, d("Hips"), d("Head"), d("UpperLeg_L"), int(starts[bi("LowerLeg_L")]), frames)
    W = turn_onto(up, np.array([0.0, 1.0, 0.0]))
    legs = [(d(f"UpperLeg_{s}"), int(starts[bi(f"LowerLeg_{s}")]), int(starts[bi(f"Foot_{s}")])) for s in "LR"]
    rig_leg = leg_length(P, *legs[0], *legs[1])
    body_leg = leg_length(Pb, *[bi(f"{p}_{s}") for s in "LR" for p in ("UpperLeg", "LowerLeg", "Foot")])
    if rig_leg < 1e-9:
        raise RetargetError("rig: the legs have no length in the rest pose")
    up_b = Pb[bi("Head")] - Pb[bi("Hips")]
    up_b /= np.linalg.norm(up_b)
    A = np.tile(np.eye(3), (B, 1, 1))  # rig rest -> reference, per body joint (world)
    S = np.tile(np.eye(3), (B, 1, 1))  # body standing pose -> reference
    M = np.tile(np.eye(3), (B, 1, 1))
    for b in range(B):  # parents first, so a joint without an aim can take its parent's alignment
        name, parent = body.skeleton.names[b], body.skeleton.parents[b]
        A[b] = A[parent] if parent >= 0 else np.eye(3)
        S[b] = S[parent] if parent >= 0 else np.eye(3)
        aims, axis = BODY_AIMS.get(name, ((), None))
        aim = next((a for a in aims if drivers[bidx[a]] >= 0), None) if drivers[b] >= 0 else None
        end = skeleton.end_sites.get(int(drivers[b])) if drivers[b] >= 0 else None
        if aim is None and aims and end is not None and np.linalg.norm(end) > 1e-9 * rig_leg:
            aim = aims[0]  # the rig stops here (a forearm without a hand, a foot without toes): its End Site aims
            rig_dir = W @ G[drivers[b]] @ end
        elif aim is not None:
            rig_dir = W @ (P[starts[bidx[aim]]] - P[drivers[b]])
            if np.linalg.norm(rig_dir) < 1e-9 * rig_leg:
                rig_dir = W @ (P[starts[bidx[aim]]] - P[starts[b]])
        if aim is not None:
            body_dir = Pb[bidx[aim]] - Pb[b]
            if np.linalg.norm(rig_dir) > 1e-9 * rig_leg:
                if axis == "left":  # torso and feet: the bone and the hips' (or shoulders') line
                    part = "upper" if name in ("Spine", "Chest", "Neck") else "lower"
                    A[b] = bone_frame(body_dir, trunk[part][0]) @ bone_frame(rig_dir, W @ rig_trunk[part][0]).T
                    S[b] = np.eye(3)
                else:  # a limb: swung (shortest turn) onto the T-pose, as a person lifts the arms sideways
                    target = t_pose_direction(name, body_dir, up_b, trunk["upper"][0])
                    A[b] = turn_onto(rig_dir / np.linalg.norm(rig_dir), target)
                    S[b] = turn_onto(body_dir / np.linalg.norm(body_dir), target)
        if drivers[b] >= 0:
            M[b] = G[drivers[b]].T @ W.T @ A[b].T @ S[b] @ Gb[b]
    if frames is not None:
        names, parents = body.skeleton.names, body.skeleton.parents
        also = mean_fit_rig_joints(drivers, names, parents, MEAN_FIT_JOINTS + ("Foot_L", "Foot_R"))
        planted, G_frames = calibrate_limbs(M, skeleton, frames, W, drivers, starts, body.local_positions, bidx,
                                            rig_leg, also)
        fit = MEAN_FIT_JOINTS + tuple(f for f in ("Foot_L", "Foot_R") if f not in planted)
        fit_to_mean_pose(M, skeleton, frames, drivers, names, parents, body.local_positions,
                         body.reference_rotations, fit, G=G_frames)
    spread = frozenset(bidx[b] for b in ("Spine", "Chest", "Neck"))
    return _Plan(drivers, chains, W, body_leg / rig_leg, M, G, d("Hips"), up, spread, (bi("Foot_L"), bi("Foot_R")))


def _reference_pose(motion_or_pose, frame):
    """None, a frame index of ``motion_or_pose``, or a one-frame Motion -> the plan's reference argument."""
    if frame is None:
        return None
    if isinstance(frame, Motion):
        return frame.local_rotations[0], frame.local_positions[0]
    if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)) or \
            not 0 <= frame < motion_or_pose.num_frames:
        last = motion_or_pose.num_frames - 1
        raise RetargetError(f"reference_frame: {frame!r} is outside the clip's frames 0..{last}")
    return motion_or_pose.local_rotations[frame], motion_or_pose.local_positions[frame]


def make_plan(motion: Motion, mapping: RigMapping, *, body: Body | None = None, reference_frame=None) -> _Plan:
    """What rig_to_body / body_to_rig compute before the frames, for a rig (``motion``'s skeleton; its frames
    give the up axis when the rest pose is not a standing pose): pass it as ``plan=`` to repeated calls."""
    return _plan(motion.skeleton, mapping, body or default_body(), _reference_pose(motion, reference_frame), motion)
