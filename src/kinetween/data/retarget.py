"""Retargeting between a user's rig and the model's body (the 22-joint training skeleton).

    mapping = detect_mapping(clip.skeleton)           # or load_mapping("map.json")
    body, mask = rig_to_body(clip, mapping)           # the motion on the training skeleton; mask: joints present
    back = body_to_rig(body, mapping, clip)           # the user's rig again: joints, names, channels, units

Correspondence: ``RigMapping`` maps each body joint to an ordered chain of rig joints (``rig_names.find_body_parts``
finds it from the names and the hierarchy). The last joint of a chain (its *driver*) carries the body joint's
rotation; the others (extra spine joints, a hip bone, a collar split in two) share it when the motion goes back;
twist bones after the chain, and joints outside the body (fingers, eyes, props), follow the key poses.

The plan (``retarget_plan``): the reference pose, the world turn W, the scale and the per-joint M that
carry rotations between the two skeletons, calibrated from the motion.
"""

from __future__ import annotations

import numpy as np

from kinetween.data.body import BODY_ANKLE_HEIGHT, BODY_JOINTS
from kinetween.data.kinematics import forward_kinematics, with_ancestors
from kinetween.data.limb_calibration import calibration_step, hinge_elbows
from kinetween.data.motion import Motion, interpolate_poses
from kinetween.data.reference_pose import rotmat_power
from kinetween.data.retarget_plan import (Body, _Plan, _plan, _reference_pose, body_of_model,  # noqa: F401
                                          default_body, make_body, make_plan)
from kinetween.data.rig_mapping import (MAPPING_FORMAT, MAPPING_VERSION, RigMapping, _chain,  # noqa: F401
                                        check_mapping, detect_mapping, is_body_skeleton, load_mapping,
                                        mapping_from_json, mapping_to_json, save_mapping, standing_height, units_of)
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
    step = calibration_step(motion.num_frames)  # the percentile needs no more frames
    frames = Motion(motion.skeleton, motion.fps / step, motion.local_rotations[::step], motion.local_positions[::step])
    # rig_to_body's rotations and placement without the elbows' hinge or the quaternions, and only down the legs:
    # the feet need nothing else.
    Gb, Lb, hips = _body_globals(frames, plan, body, joints=plan.feet)
    pos = _placed(Gb, Lb, body, hips + _lift(plan, 0.0))  # lift: ankle height - 0
    _, P = forward_kinematics(Lb, pos, body.skeleton.parents, joints=list(plan.feet))
    low = float(np.percentile(P[:, list(plan.feet), 1].min(axis=1), 5))
    return (low - BODY_ANKLE_HEIGHT) / plan.scale


def _lift(plan: _Plan, floor: float) -> np.ndarray:
    """(3,) the body-world offset that puts the rig's floor at the body's: its ankles at BODY_ANKLE_HEIGHT."""
    return np.array([0.0, BODY_ANKLE_HEIGHT - plan.scale * floor, 0.0])


def _body_globals(motion: Motion, plan: _Plan, body: Body, joints=None):
    """A motion on the rig -> the body's global and local rotations (T, B, 3, 3) before the elbows' hinge, and its
    hips' world position (T, 3) before the lift onto the floor. ``joints``: the body joints needed (None: all);
    only they and their ancestors are computed (the same values; the others' rows are left unset)."""
    parents = body.skeleton.parents
    need = with_ancestors(joints, parents)
    G, P = forward_kinematics(motion.local_rotations, motion.local_positions, motion.skeleton.parents,
                              joints=[int(d) for d, n in zip(plan.drivers, need) if d >= 0 and n] + [plan.rig_root])
    T, B = motion.num_frames, body.skeleton.num_joints
    ref_local = quat_to_rotmat(body.reference_rotations)
    Gb = np.empty((T, B, 3, 3))
    Lb = np.empty((T, B, 3, 3))
    for b, p in enumerate(parents):
        if not need[b]:
            continue
        if plan.drivers[b] >= 0:
            Gb[:, b] = plan.W @ G[:, plan.drivers[b]] @ plan.M[b]
            Lb[:, b] = Gb[:, b] if p < 0 else np.swapaxes(Gb[:, p], -1, -2) @ Gb[:, b]
        else:
            Lb[:, b] = ref_local[b]
            Gb[:, b] = ref_local[b] if p < 0 else Gb[:, p] @ ref_local[b]
    return Gb, Lb, plan.scale * (P[:, plan.rig_root] @ plan.W.T)


def rig_to_body(motion: Motion, mapping: RigMapping, *, body: Body | None = None, reference_frame=None,
                floor: float | None = None, plan: _Plan | None = None):
    """A motion on the user's rig -> (the motion on the body, mask (B,) of the body joints the rig has).

    Body joints the rig lacks keep the body's reference pose relative to their parent (the mask says they are
    absent, so scoring can leave them out). ``reference_frame``: a frame of ``motion`` (or a one-frame Motion) to
    use as the rig's reference pose instead of its rest offsets. ``floor``: the rig's floor height (``rig_floor``;
    default: from ``motion``); give the same to ``body_to_rig``."""
    body = body or default_body()
    plan = plan or _plan(motion.skeleton, mapping, body, _reference_pose(motion, reference_frame), motion)
    Gb, Lb, hips = _body_globals(motion, plan, body)
    hinge_elbows(Gb, Lb, body.skeleton.parents, body.local_positions,
                 {n: i for i, n in enumerate(body.skeleton.names)}, plan.drivers >= 0)
    if floor is None:
        floor = rig_floor(motion, mapping, plan, body)
    pos = _placed(Gb, Lb, body, hips + _lift(plan, floor))
    return Motion(body.skeleton, motion.fps, _to_quat(Lb), pos), plan.mask


def _placed(Gb, Lb, body: Body, world) -> np.ndarray:
    """(T, B, 3) the body's local translations with its trajectory joint at ``world`` (T, 3) in the body's world."""
    T, B = Lb.shape[:2]
    pos = np.broadcast_to(body.local_positions, (T, B, 3)).copy()
    h = body.trajectory_joint
    hp = body.skeleton.parents[h]
    if hp >= 0:
        _, Pb = forward_kinematics(Lb[:, :h], pos[:, :h], body.skeleton.parents[:h])
        world = (np.swapaxes(Gb[:, hp], -1, -2) @ (world - Pb[:, hp])[..., None])[..., 0]
    pos[:, h] = world
    return pos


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
