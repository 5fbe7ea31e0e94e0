"""Limb frames that rest poses cannot fix, calibrated from the motion itself when a rig is retargeted onto the
body (``data.retarget``): the twist of each upper arm, forearm, thigh and shin about its bone (which way its elbow
or knee bends) and the roll of each foot about its bone (how it stands on the floor).

Both change only ``M``, the constant per-joint rotation of the retargeting plan (G_body = W @ G_rig @ M): joint
positions stay as they were, and the motion comes back to the rig exactly. ``body_offsets`` (B, 3): the body's joint
translations; ``drivers`` / ``starts`` (B,): the rig joint that carries each body joint's rotation / starts its
chain, -1 where absent; ``bidx``: body joint name -> index; ``W``: rig world -> body world.
"""

from __future__ import annotations

import numpy as np

from kinetween.data.body import BODY_AIMS, BODY_HINGES, BODY_PLANTED_UP, PLANTED_SPREAD_DEG
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion
from kinetween.data.reference_pose import about_axis, bent_frames, cross, hinge_twist, signed_angle
from kinetween.data.rotations import quat_inverse, quat_multiply
from kinetween.data.skeleton import Skeleton

# At most about this many evenly spaced frames of a clip are read by the calibrations (limbs, mean pose, floor):
# 400 against 2,000 changes the calibrated rotations by at most 0.6 degrees on 9 clips of the three other rigs and
# halves a first call's rig context (cmu_131/131_01.bvh, 994 frames: 21 -> 14 ms beside training).
CALIBRATION_FRAMES = 400
_MIN_BENT_FRAMES = 5  # a limb bent (by more than 20 degrees) in fewer calibration frames keeps its reference twist


def calibration_step(num_frames: int) -> int:
    """Every how many frames of a clip the calibrations read (``CALIBRATION_FRAMES`` at most, about)."""
    return max(1, -(-num_frames // CALIBRATION_FRAMES))


def calibrate_limbs(M, skeleton: Skeleton, frames: Motion, W, drivers, starts, body_offsets, bidx,
                    rig_leg: float, also=()) -> tuple[set[str], np.ndarray]:
    """``twist_hinges`` then ``plant_feet`` on one forward kinematics of ``CALIBRATION_FRAMES`` evenly spaced frames of
    ``frames`` (the plane of a bend or a planted foot needs no more); M is changed in place. ``also``: more rig
    joints for the same forward kinematics (the mean-pose fit's, which then needs none of its own). Returns the
    feet ``plant_feet`` could judge and the rig's global rotations in those frames (NaN for joints not computed)."""
    step = calibration_step(frames.num_frames)
    G, P = forward_kinematics(frames.local_rotations[::step], frames.local_positions[::step], skeleton.parents,
                              joints=sorted(set(_limb_joints(skeleton, drivers, starts, bidx)) | set(also)))
    twist_hinges(M, skeleton, G, P, W, drivers, starts, body_offsets, bidx)
    return plant_feet(M, skeleton, G, P, frames.fps / step, W, drivers, starts, body_offsets, bidx, rig_leg), G


def _limb_joints(skeleton: Skeleton, drivers, starts, bidx) -> list[int]:
    """The rig joints ``twist_hinges`` and ``plant_feet`` read (forward kinematics computes these and their
    ancestors only: not the head, the fingers or the props)."""
    names = [*BODY_HINGES, *(v[0] for v in BODY_HINGES.values()), *(v[1] for v in BODY_HINGES.values()),
             *BODY_PLANTED_UP, *(f.replace("Foot", "Toes") for f in BODY_PLANTED_UP)]
    return sorted({int(j) for n in names for j in (drivers[bidx[n]], starts[bidx[n]]) if j >= 0})


def twist_hinges(M, skeleton: Skeleton, G, P, W, drivers, starts, body_offsets, bidx) -> None:
    """Turn each mapped upper arm, forearm, thigh and shin about its bone so that the motion's elbow and knee bends
    have the body's normals in its frame (``reference_pose.hinge_twist``, ``body.BODY_HINGES``); M is changed
    in place. A hand, aligned with its forearm, turns with it (a foot has its own alignment, from the toes and the
    hips). Limbs the motion never bends keep the reference pose's twist.
    ``G``, ``P``: the rig's global rotations and positions in the motion's frames."""
    for upper, (mid, end, normal_upper, normal_mid) in BODY_HINGES.items():
        bu, bm, be = bidx[upper], bidx[mid], bidx[end]
        if drivers[bu] < 0 or drivers[bm] < 0:
            continue
        if starts[be] >= 0:
            p_end = P[:, starts[be]]
        elif skeleton.end_sites.get(int(drivers[bm])) is not None:  # a forearm without a hand: its End Site
            p_end = P[:, drivers[bm]] + G[:, drivers[bm]] @ skeleton.end_sites[int(drivers[bm])]
        else:
            continue
        limb = (P[:, drivers[bu]], P[:, starts[bm]], p_end)  # bends are the same in the rig's world
        bent = bent_frames(*limb)
        if bent.sum() < _MIN_BENT_FRAMES:
            continue  # never bent enough to tell: the reference pose's twist stays
        c = cross(limb[1][bent] - limb[0][bent], limb[2][bent] - limb[1][bent])
        c /= np.linalg.norm(c, axis=-1, keepdims=True)
        turns = []
        for b, bone, normal in ((bu, body_offsets[bm], normal_upper), (bm, body_offsets[be], normal_mid)):
            # the mean unit normal in the joint's body frame, (W G M)^T c_body = M^T G^T c_rig, summed over frames
            n = M[b].T @ np.einsum("tji,tj->i", G[bent, drivers[b]], c) / bent.sum()
            angle = hinge_twist(n, bone, np.asarray(normal))
            turns.append(None if angle is None else about_axis(bone / np.linalg.norm(bone), angle))
        for b, turn in zip((bu, bm), turns):
            if turn is not None:
                M[b] = M[b] @ turn
        if turns[1] is not None and end not in BODY_AIMS and drivers[be] >= 0:  # a hand turns with its forearm
            M[be] = M[be] @ turns[1]


def plant_feet(M, skeleton: Skeleton, G, P, fps: float, W, drivers, starts, body_offsets, bidx,
               rig_leg: float) -> set[str]:
    """Roll each mapped foot (and the toes, aligned with it) about its bone so that where the motion has it flat on
    the floor, it stands as the training body's planted feet do (``body.BODY_PLANTED_UP``); M is changed in
    place. A foot's bone (ankle to ball, or to its End Site) fixes its alignment only up to a roll about that bone:
    the training skeleton's own rest pose (every bone along X) left its feet rolled by 180 degrees, CMU's and
    ReActIdle's by 20-35, their rotation features up to 7 std off the training data's. Only the roll: also tipping
    the foot so that the whole sole is as flat as the body's (the rigs put the ball at other heights) scored worse on
    ``benchmarks/other_rigs.py`` (cmu_131 1.26x against 1.17x at 5 frames). Flat: the ankle and the ball (the
    toes' joint, or the foot's End Site) each within 3% of the leg's length of their 5th-percentile height, the
    ankle moving under 15% of it per second, in at least 5 frames that agree. Feet never flat in the motion, or
    already within the training data's own spread (``PLANTED_SPREAD_DEG``), are left as they are. Returns the feet
    judged (turned or found within the spread)."""
    up = np.array([0.0, 1.0, 0.0])
    judged = set()
    for foot, planted_up in BODY_PLANTED_UP.items():
        f, toes = int(drivers[bidx[foot]]), bidx[foot.replace("Foot", "Toes")]
        if f < 0 or len(P) < 6:
            continue
        if starts[toes] >= 0:
            ball = P[:, starts[toes]]
        elif skeleton.end_sites.get(f) is not None:
            ball = P[:, f] + G[:, f] @ skeleton.end_sites[f]
        else:
            continue
        low = [(h < np.percentile(h, 5) + 0.03 * rig_leg)[1:] for h in (P[:, f] @ W.T @ up, ball @ W.T @ up)]
        still = np.linalg.norm(np.diff(P[:, f], axis=0), axis=-1) * fps < 0.15 * rig_leg
        flat = low[0] & low[1] & still
        if flat.sum() < 5:
            continue
        local_up = np.einsum("tji,j->ti", (W @ G[1:, f] @ M[bidx[foot]])[flat], up).mean(axis=0)
        if np.linalg.norm(local_up) < 0.9:  # the frames disagree: no one way the foot stands
            continue
        local_up /= np.linalg.norm(local_up)
        target = np.asarray(planted_up) / np.linalg.norm(planted_up)
        bone = body_offsets[toes] / np.linalg.norm(body_offsets[toes])
        turn = about_axis(bone, signed_angle(bone, target, local_up))
        judged.add(foot)
        if np.degrees(np.arccos(np.clip((np.trace(turn) - 1) / 2, -1.0, 1.0))) <= PLANTED_SPREAD_DEG:
            continue
        M[bidx[foot]] = M[bidx[foot]] @ turn
        if drivers[toes] >= 0 and foot.replace("Foot", "Toes") not in BODY_AIMS:
            M[toes] = M[toes] @ turn
    return judged


def forearm_twist(motion: Motion, pairs=(("LowerArm_L", "Hand_L"), ("LowerArm_R", "Hand_R"))) -> Motion:
    """A motion on the body with each hand's twist about the forearm's bone moved into the forearm, frame by
    frame: the same joint positions and the same hand orientations, with the forearm turning (pronation and
    supination) as the training body's forearms do. Rigs differ in which joint carries that twist: on the CMU salsa
    rig it is the hand (its twist about the bone varies by 25 degrees, std, against the training body's 0-4, so the
    retargeted clips' hand rotations sat up to 13 std off the training data's and, trained on, would have inflated
    the residual scale of those columns tenfold). Used on retargeted clips before training (``prepare``); it is
    not invertible in general, so the in-betweening path (``retarget.rig_to_body`` / ``body_to_rig``) keeps the
    rig's own split."""
    names = motion.skeleton.names
    rot = np.array(motion.local_rotations, dtype=np.float64, copy=True)  # (T, J, 4) XYZW
    for forearm, hand in pairs:
        f, h = names.index(forearm), names.index(hand)
        axis = motion.local_positions[0, h] / np.linalg.norm(motion.local_positions[0, h])
        q = rot[:, h]
        twist = np.concatenate([(q[:, :3] @ axis)[:, None] * axis, q[:, 3:]], axis=1)
        norm = np.linalg.norm(twist, axis=1, keepdims=True)
        twist = np.where(norm > 1e-9, twist / np.maximum(norm, 1e-12), np.array([0.0, 0.0, 0.0, 1.0]))
        rot[:, f] = np.asarray(quat_multiply(rot[:, f], twist))
        rot[:, h] = np.asarray(quat_multiply(quat_inverse(twist), q))
    return Motion(motion.skeleton, motion.fps, rot, motion.local_positions)


# An elbow bent by less than this is nearly straight: its bend plane says little, so the turn fades in from 5 degrees.
_HINGE_FADE_DEG = (5.0, 20.0)


def hinge_elbows(Gb: np.ndarray, Lb: np.ndarray, body_parents, body_offsets, bidx, driven) -> None:
    """Turn each upper arm about its bone, frame by frame, so that its elbow bends about the training body's hinge
    (``body.BODY_HINGES``: the forearm's bone in the plane across the upper arm's normal); the forearm's world
    rotation stays, so every joint position and every rotation below the elbow is unchanged. ``Gb``, ``Lb``
    (T, B, 3, 3): the body's global and local rotations, changed in place; ``driven`` (B,) bool.

    Why: the training body's elbows bend about one axis in the upper arm's frame (the component of the forearm's
    bone along it is 0 in every frame of the Bandai data, so its feature's std is the floor, 0.05), and so do the
    CMU rigs' after ``twist_hinges``. A rig with ball-jointed elbows animated by real capture (ReActIdle) moves the
    forearm out of that plane by 6 degrees (median) to 30 (95th percentile), which puts those features 8-11 std
    outside anything trained on; in still idle windows the model answered with a step (7 cm of error where
    interpolation has 0.1). The constant twist of ``twist_hinges`` fixes the mean plane, this the frames. The turn
    fades in with the bend (from 5 to 20 degrees: a straight arm has no plane) and out for bends within 30 degrees
    of sideways (where the nearer of the two in-plane directions switches), so it is continuous in the motion."""
    r0, r1 = np.sin(np.radians(_HINGE_FADE_DEG))
    for upper, (lower, end, normal, _) in BODY_HINGES.items():
        if not upper.startswith("UpperArm"):
            continue
        u, lo, e = bidx[upper], bidx[lower], bidx[end]
        if not (driven[u] and driven[lo]):
            continue
        a = body_offsets[lo] / np.linalg.norm(body_offsets[lo])  # the upper arm's bone in its frame
        n = np.asarray(normal, dtype=np.float64)
        h = n - a * (a @ n)
        h /= np.linalg.norm(h)
        target = -cross(a, h)  # where the forearm bends to, across the bone: (a x forearm) is along the normal
        v = Lb[:, lo] @ (body_offsets[e] / np.linalg.norm(body_offsets[e]))  # the forearm's bone, upper arm's frame
        across = v - np.outer(v @ a, a)
        bend = np.linalg.norm(across, axis=-1)
        phi = np.arctan2(cross(across, target) @ a, across @ target)  # the turn about a onto target
        phi = np.where(np.abs(phi) > np.pi / 2, phi - np.sign(phi) * np.pi, phi)  # or onto -target (bent back)
        weight = np.clip((bend - r0) / (r1 - r0), 0.0, 1.0) * np.clip((np.pi / 2 - np.abs(phi)) / np.radians(30), 0, 1)
        turn = about_axis(a, weight * phi)  # (T, 3, 3)
        Gb[:, u] = Gb[:, u] @ np.swapaxes(turn, -1, -2)
        p = body_parents[u]
        Lb[:, u] = Gb[:, u] if p < 0 else np.swapaxes(Gb[:, p], -1, -2) @ Gb[:, u]
        Lb[:, lo] = turn @ Lb[:, lo]
