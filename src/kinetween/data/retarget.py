"""Retargeting between a user's rig and the model's body (the 22-joint training skeleton).

    mapping = detect_mapping(clip.skeleton)           # or load_mapping("map.json")
    body, mask = rig_to_body(clip, mapping)           # the motion on the training skeleton; mask: joints present
    back = body_to_rig(body, mapping, clip)           # the user's rig again: joints, names, channels, units

Correspondence: ``RigMapping`` maps each body joint to an ordered chain of rig joints (``rig_names.find_body_parts``
finds it from the names and the hierarchy). The last joint of a chain (its *driver*) carries the body joint's
rotation; the others (extra spine joints, a hip bone, a collar split in two) share it when the motion goes back;
twist bones after the chain, and joints outside the body (fingers, eyes, props), follow the key poses.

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
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion, interpolate_poses
from kinetween.data.limb_calibration import calibrate_limbs
from kinetween.data.mean_pose_fit import MEAN_FIT_JOINTS, fit_to_mean_pose
from kinetween.data.reference_pose import (body_frames, bone_frame, leg_length, rotmat_power, t_pose_direction,
                                           turn_onto, world_up)
from kinetween.data.rig_mapping import (MAPPING_FORMAT, MAPPING_VERSION, RigMapping, _chain,  # noqa: F401
                                        check_mapping, detect_mapping, is_body_skeleton, load_mapping,
                                        mapping_from_json, mapping_to_json, save_mapping, standing_height, units_of)
from kinetween.data.rig_names import BODY_AIMS, BODY_ANKLE_HEIGHT, BODY_JOINTS, BODY_STANDING_POSE
from kinetween.data.rotations import quat_fix_sign_flips, quat_to_rotmat, rotmat_to_quat
from kinetween.data.skeleton import Skeleton
from kinetween.errors import RetargetError

def describe_mapping(mapping: RigMapping, skeleton: Skeleton | None = None) -> str:
    """The mapping as text for ``kinetween map``: each body joint and its rig joints (the driver last in the
    chain, twist bones marked), the body joints the rig lacks, the unmapped joints and the notes."""
    lines = []
    if skeleton is not None:
        plan = _plan(skeleton, mapping, default_body(), None)
        up = "XYZ"[int(np.argmax(np.abs(plan.up)))]
        lines.append(f"rig: {skeleton.num_joints} joints, {up}-up, standing height "
                     f"{standing_height(skeleton, plan.up):.4g} ({units_of(standing_height(skeleton, plan.up))}); "
                     f"root translation scaled x{plan.scale:.4g} to the body")
    groups = mapping.groups
    for b in BODY_JOINTS[1:]:
        g = groups.get(b)
        if g is None:
            lines.append(f"  {b:<11} -  (absent: reference pose, left out of scoring)")
            continue
        marks = []
        chain = set(skeleton.names[j] for j in _chain(skeleton, g)) if skeleton is not None else set(g)
        for n in g:
            marks.append(n if n in chain else f"{n} (twist, follows the key poses)")
        lines.append(f"  {b:<11} <- {', '.join(marks)}")
    un = mapping.unmapped
    lines.append(f"unmapped ({len(un)}, follow the key poses): {', '.join(un) if un else 'none'}")
    for n in mapping.notes:
        lines.append(f"note: {n}")
    return "\n".join(lines)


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
        planted = calibrate_limbs(M, skeleton, frames, W, drivers, starts, body.local_positions, bidx, rig_leg)
        fit = MEAN_FIT_JOINTS + tuple(f for f in ("Foot_L", "Foot_R") if f not in planted)
        fit_to_mean_pose(M, skeleton, frames, drivers, body.skeleton.names, body.skeleton.parents,
                         body.local_positions, body.reference_rotations, fit)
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


def _to_quat(R: np.ndarray) -> np.ndarray:
    return quat_fix_sign_flips(np.asarray(rotmat_to_quat(R)), dim=0)


def rig_floor(motion: Motion, mapping: RigMapping, plan: _Plan | None = None, body: Body | None = None) -> float:
    """The rig's floor: the height along its up axis (file units) that ``_lift`` takes to the body's floor, so
    that the body's lower ankle, on the 5th percentile of the motion's frames retargeted onto it, is at
    BODY_ANKLE_HEIGHT (the feet touch the floor now and then; a percentile, because a glitch or a calibration frame
    can put an ankle far below the others). Rigs put their world origin anywhere (ReActIdle's is at the hips), so
    the body is stood on its own floor from this. Measured on the body, not on the rig: the body hangs its legs
    from its own hips, so a rig whose hip joints sit lower under its root (CMU's, 9 cm against the body's 2) would
    otherwise put the body's feet above the floor (5 to 7 cm on cmu_131) or below it (5 cm on cmu_salsa). On the
    training skeleton's own proportions this is the rig's lower ankle on the 5th percentile, as before."""
    plan = plan or _plan(motion.skeleton, mapping, default_body(), None, motion)
    body = body or default_body()
    step = max(1, motion.num_frames // 2000)  # the percentile needs no more frames
    frames = Motion(motion.skeleton, motion.fps / step, motion.local_rotations[::step], motion.local_positions[::step])
    on_body, _ = rig_to_body(frames, mapping, body=body, floor=0.0, plan=plan)  # lift: ankle height - 0
    _, P = forward_kinematics(on_body.local_rotations, on_body.local_positions, body.skeleton.parents,
                              joints=list(plan.feet))
    low = float(np.percentile(P[:, list(plan.feet), 1].min(axis=1), 5))
    return (low - BODY_ANKLE_HEIGHT) / plan.scale


def _lift(plan: _Plan, floor: float) -> np.ndarray:
    """(3,) the body-world offset that puts the rig's floor at the body's: its ankles at BODY_ANKLE_HEIGHT."""
    return np.array([0.0, BODY_ANKLE_HEIGHT - plan.scale * floor, 0.0])


def make_plan(motion: Motion, mapping: RigMapping, *, body: Body | None = None, reference_frame=None) -> _Plan:
    """What rig_to_body / body_to_rig compute before the frames, for a rig (``motion``'s skeleton; its frames
    give the up axis when the rest pose is not a standing pose): pass it as ``plan=`` to repeated calls."""
    return _plan(motion.skeleton, mapping, body or default_body(), _reference_pose(motion, reference_frame), motion)


def rig_to_body(motion: Motion, mapping: RigMapping, *, body: Body | None = None, reference_frame=None,
                floor: float | None = None, plan: _Plan | None = None):
    """A motion on the user's rig -> (the motion on the body, mask (B,) of the body joints the rig has).

    Body joints the rig lacks keep the body's reference pose relative to their parent (the mask says they are
    absent, so scoring can leave them out). ``reference_frame``: a frame of ``motion`` (or a one-frame Motion) to
    use as the rig's reference pose instead of its rest offsets. ``floor``: the rig's floor height (``rig_floor``;
    default: from ``motion``); give the same to ``body_to_rig``."""
    body = body or default_body()
    plan = plan or _plan(motion.skeleton, mapping, body, _reference_pose(motion, reference_frame), motion)
    G, P = forward_kinematics(motion.local_rotations, motion.local_positions, motion.skeleton.parents,
                              joints=[int(d) for d in plan.drivers if d >= 0] + [plan.rig_root])
    T, B = motion.num_frames, body.skeleton.num_joints
    ref_local = quat_to_rotmat(body.reference_rotations)
    Gb = np.empty((T, B, 3, 3))
    Lb = np.empty((T, B, 3, 3))
    for b, p in enumerate(body.skeleton.parents):
        if plan.drivers[b] >= 0:
            Gb[:, b] = plan.W @ G[:, plan.drivers[b]] @ plan.M[b]
            Lb[:, b] = Gb[:, b] if p < 0 else np.swapaxes(Gb[:, p], -1, -2) @ Gb[:, b]
        else:
            Lb[:, b] = ref_local[b]
            Gb[:, b] = ref_local[b] if p < 0 else Gb[:, p] @ ref_local[b]
    pos = np.broadcast_to(body.local_positions, (T, B, 3)).copy()
    h = body.trajectory_joint
    if floor is None:
        floor = rig_floor(motion, mapping, plan, body)
    world = plan.scale * (P[:, plan.rig_root] @ plan.W.T) + _lift(plan, floor)
    hp = body.skeleton.parents[h]
    if hp >= 0:
        _, Pb = forward_kinematics(Lb[:, :h], pos[:, :h], body.skeleton.parents[:h])
        world = (np.swapaxes(Gb[:, hp], -1, -2) @ (world - Pb[:, hp])[..., None])[..., 0]
    pos[:, h] = world
    return Motion(body.skeleton, motion.fps, _to_quat(Lb), pos), plan.mask


def _base_frames(template: Motion, T: int, at, fps: float):
    """The rig's own values on every output frame, for the joints the body does not drive: the template's frames
    (``at`` None: T frames or one) or its key poses placed at output frames ``at``, interpolated between them."""
    if at is None:
        if template.num_frames not in (1, T):
            raise RetargetError(f"template: {template.num_frames} frames for a body motion of {T} frames "
                                "(give one frame, the same count, or at=)")
        rot = np.broadcast_to(template.local_rotations, (T,) + template.local_rotations.shape[1:]).copy()
        pos = np.broadcast_to(template.local_positions, (T,) + template.local_positions.shape[1:]).copy()
        return rot, pos
    at = np.asarray(at, dtype=np.int64)
    if len(at) != template.num_frames or len(set(at.tolist())) != len(at):
        raise RetargetError(f"at: {len(at)} distinct output frames expected for the template's {template.num_frames} "
                            "key poses")
    order = np.argsort(at)
    return interpolate_poses(at[order] / fps, template.local_rotations[order], template.local_positions[order],
                             np.arange(T) / fps, degree=3)


def _rig_frames(plan: _Plan, Gb, Pb, sk: Skeleton, base_rot, base_pos, body: Body, lift):
    """Body globals (T, B, 3, 3) and positions (T, B, 3) -> the rig's local rotation matrices and translations.
    Joint-major inside (each joint's frames contiguous, as in ``forward_kinematics``): the same products."""
    T, J = base_rot.shape[:2]
    L = quat_to_rotmat(np.ascontiguousarray(np.moveaxis(base_rot, 1, 0)))  # (J, T, 3, 3)
    Gb = np.moveaxis(Gb, -3, 0)  # (B, T, 3, 3)
    G = np.empty((J, T, 3, 3))
    eye = np.eye(3)
    member = {c[0]: b for b, c in plan.chains.items()}
    in_chain = {j for c in plan.chains.values() for j in c}
    needed = set()  # joints whose globals are read: chain joints' parents, and their ancestors
    for j in in_chain:
        p = sk.parents[j]
        while p >= 0 and p not in needed:
            needed.add(p)
            p = sk.parents[p]
    for j, p in enumerate(sk.parents):
        if j in member:
            b = member[j]
            chain = plan.chains[b]
            Gp = G[p] if p >= 0 else eye
            target = plan.W.T @ Gb[b] @ plan.M[b].T
            n = len(chain)
            if n > 1 and b in plan.spread:  # a spine or neck bent evenly along its joints
                ref_p = plan.ref_globals[p] if p >= 0 else eye
                X = [ref_p.T @ plan.ref_globals[c] for c in chain]
                delta = np.swapaxes(Gp, -1, -2) @ target @ X[-1].T
                for k, c in enumerate(chain[:-1]):
                    G[c] = Gp @ rotmat_power(delta, (k + 1) / n) @ X[k]
            for c in chain[:-1] if b not in plan.spread else ():  # a limb's hip bone or collar ahead of its
                G[c] = (G[sk.parents[c]] if sk.parents[c] >= 0 else eye) @ L[c]  # driver keeps the rig's values
            G[chain[-1]] = target
        elif j not in in_chain and j in needed:  # not the fingers, eyes or props: nothing reads their globals
            G[j] = L[j] if p < 0 else G[p] @ L[j]
    for j in in_chain:
        p = sk.parents[j]
        L[j] = G[j] if p < 0 else np.swapaxes(G[p], -1, -2) @ G[j]
    L, G = np.moveaxis(L, 0, 1), np.moveaxis(G, 0, 1)  # (T, J, 3, 3) views
    pos = base_pos.copy()
    r = plan.rig_root
    world = ((Pb[:, body.trajectory_joint] - lift) / plan.scale) @ plan.W  # W orthonormal: W.T @ x, row-wise
    p = sk.parents[r]
    if p >= 0:
        _, Pr = forward_kinematics(L[:, :r], pos[:, :r], sk.parents[:r])
        world = (np.swapaxes(G[:, p], -1, -2) @ (world - Pr[:, p])[..., None])[..., 0]
    pos[:, r] = world
    return L, pos


def body_to_rig(body_motion: Motion, mapping: RigMapping, template: Motion, *, at=None, body: Body | None = None,
                reference_frame=None, floor: float | None = None, plan: _Plan | None = None,
                key_joints: np.ndarray | None = None) -> Motion:
    """A motion on the body -> the same motion on the user's rig (``template``'s skeleton: its joints, names,
    channel layout, rest offsets and units; the body motion's frames and fps).

    Driver joints take the body's rotations; the other joints of a chain share the rotation from the chain's
    parent to its driver evenly; twist bones and joints outside the body take the template's values: its frames
    (``at`` None: as many frames as the body motion, or one), or its key poses placed at output frames ``at`` and
    interpolated between them. With ``at``, every key pose is exact on every joint: the difference between each key
    pose and its retargeted version is interpolated between the keys and added back, then the keys are copied.
    ``key_joints`` (K, J) bool, in the order of ``at`` (None: all): the rig joints each key pose keys (a partial key
    pose, ``--joints``); a joint's difference is interpolated through the keys that key it, and only they are
    copied, so a partial key's free joints stay generated."""
    body = body or default_body()
    sk = template.skeleton
    plan = plan or _plan(sk, mapping, body, _reference_pose(template, reference_frame), template)
    T = body_motion.num_frames
    Gb, Pb = forward_kinematics(body_motion.local_rotations, body_motion.local_positions, body_motion.skeleton.parents)
    base_rot, base_pos = _base_frames(template, T, at, body_motion.fps)
    floor = rig_floor(template, mapping, plan, body) if floor is None else floor
    L, pos = _rig_frames(plan, Gb, Pb, sk, base_rot, base_pos, body, _lift(plan, floor))
    if at is not None:
        at = np.asarray(at, dtype=np.int64)
        order = np.argsort(at)
        keys = at[order]
        key_L = quat_to_rotmat(template.local_rotations[order])
        res_rot = _to_quat(np.swapaxes(L[keys], -1, -2) @ key_L)  # (K, J, 4) what the key adds to the retargeted pose
        res_pos = template.local_positions[order] - pos[keys]
        keyed = np.ones(res_pos.shape[:2], dtype=bool) if key_joints is None else np.asarray(key_joints, bool)[order]
        r_rot, r_pos = np.tile([0.0, 0.0, 0.0, 1.0], (T, sk.num_joints, 1)), np.zeros((T, sk.num_joints, 3))
        for pattern in np.unique(keyed.T, axis=0):  # the joints keyed by the same keys share one interpolation
            cols = np.flatnonzero((keyed.T == pattern).all(axis=1))
            if pattern.any():
                r_rot[:, cols], r_pos[:, cols] = interpolate_poses(
                    keys[pattern] / body_motion.fps, res_rot[pattern][:, cols], res_pos[pattern][:, cols],
                    np.arange(T) / body_motion.fps, degree=3)
        L = L @ quat_to_rotmat(r_rot)
        pos = pos + r_pos
    rot = _to_quat(L)
    if at is not None:
        frames, joints = np.nonzero(keyed)
        rot[keys[frames], joints] = template.local_rotations[order][frames, joints]
        pos[keys[frames], joints] = template.local_positions[order][frames, joints]
    return Motion(sk, body_motion.fps, rot, pos)


def rig_joints_keyed(plan: _Plan, skeleton: Skeleton, body_keyed: np.ndarray, root: int) -> np.ndarray:
    """(K, B) body joints each key pose keys -> (K, J) rig joints it keys: a rig joint goes with the body joint whose
    chain it is in, else with its nearest ancestor's (twist bones, fingers, props below a mapped joint), else with the
    body's ``root`` (joints above the rig's root)."""
    owner = np.full(skeleton.num_joints, -1)
    for b, chain in plan.chains.items():
        owner[list(chain)] = b
    for j in range(skeleton.num_joints):  # parents come before their children
        if owner[j] < 0:
            p = skeleton.parents[j]
            owner[j] = owner[p] if p >= 0 and owner[p] >= 0 else -1
    owner[owner < 0] = root
    return np.asarray(body_keyed, dtype=bool)[:, owner]


def move_rig(rig_motion: Motion, body_before: Motion, body_after: Motion, mapping: RigMapping, *,
             body: Body | None = None, reference_frame=None, floor: float | None = None,
             plan: _Plan | None = None) -> Motion:
    """``rig_motion`` moved as its body version was (``body_before`` -> ``body_after``, a turn about the vertical
    and a shift, as stitching places a clip): the same rigid motion applied at the rig's top joint."""
    body = body or default_body()
    plan = plan or _plan(rig_motion.skeleton, mapping, body, _reference_pose(rig_motion, reference_frame), rig_motion)
    floor = rig_floor(rig_motion, mapping, plan, body) if floor is None else floor
    h = body.trajectory_joint
    Ga, Pa = forward_kinematics(body_before.local_rotations[:1], body_before.local_positions[:1],
                                body.skeleton.parents)
    Gc, Pc = forward_kinematics(body_after.local_rotations[:1], body_after.local_positions[:1], body.skeleton.parents)
    R = Gc[0, h] @ Ga[0, h].T
    t = Pc[0, h] - R @ Pa[0, h]
    lift = _lift(plan, floor)
    R_rig = plan.W.T @ R @ plan.W
    t_rig = plan.W.T @ (R @ lift + t - lift) / plan.scale
    rot = rig_motion.local_rotations.copy()
    pos = rig_motion.local_positions.copy()
    for j, p in enumerate(rig_motion.skeleton.parents):
        if p < 0:
            rot[:, j] = _to_quat(R_rig @ quat_to_rotmat(rot[:, j]))
            pos[:, j] = pos[:, j] @ R_rig.T + t_rig
    return rig_motion.with_frames(rot, pos)
