"""What the bones of a rig leave free, fitted to the training data's mean pose (``data.retarget``).

Retargeting fixes each body joint's rotation from where the rig's bones point; that leaves a turn about each bone
(and, for a joint the body has no bone after (the head, the hands, the toes), the whole rotation) to the rig's
rest pose and its bone axes, which mean nothing to the body. ``limb_calibration`` fixes the elbows, knees and feet
from the motion's bends and planted feet. Here the rest is fitted: each joint's constant turn is the one that
brings its local rotations over the motion's frames closest (chordal mean) to the training data's mean local
rotation (``body.BODY_MEAN_POSE``), parents first, about the bone where the joint has one (positions do not
change), whole where it has none. Like the limb calibration this changes only ``M`` (G_body = W @ G_rig @ M), so
the motion comes back to the rig exactly.
"""

from __future__ import annotations

import numpy as np

from kinetween.data.body import BODY_AIMS, BODY_MEAN_POSE
from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion
from kinetween.data.reference_pose import about_axis
from kinetween.data.rotations import quat_to_rotmat
from kinetween.data.skeleton import Skeleton

# The joints fitted always (feet too, where the motion never stands on them: ``limb_calibration.plant_feet``).
# Chosen on the training skeleton in disguise (tests/test_retarget.py's rigs of the sample clips: every bone of the
# body's retargeted motion should come back to the source's rotation) and on ``benchmarks/other_rigs.py``:
# - the collars: the training skeleton's rest (every bone along X) turned the right collar half a turn about its
#   bone (179.8 degrees off, and the upper arm below it), so its renamed clips in-betweened at 1.6x interpolation
#   against 0.64x on the skeleton itself; fitted, 0.65x. The data's collars barely twist (each clip's mean within
#   6 degrees of all the data's);
# - the toes: 12-17 degrees off from the rest pose, 4-13 fitted; cmu_131 1.21 -> 1.08x at 5 frames;
# - not the head and the hands: their clips' means spread 8-13 degrees (a bow looks down), as far as the rest
#   pose leaves them (10-12); fitted, a bow's head came out 20 degrees off and reactidle scored 5% worse;
# - not the arms and legs: the bends (``twist_hinges``) fix them better (fitted to the mean: 1.19x, not 0.65x).
MEAN_FIT_JOINTS = ("Shoulder_L", "Shoulder_R", "Toes_L", "Toes_R")


def nearest_rotation(K: np.ndarray) -> np.ndarray:
    """(3, 3) the rotation N maximising trace(N^T K) (the polar factor of K)."""
    U, _, Vt = np.linalg.svd(K)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt


def best_twist(K: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(3, 3) the rotation R about the unit ``axis`` maximising trace(R^T K): with R = I + sin(a) X + (1 - cos a) X²
    (X the cross-product matrix of ``axis``) the trace is c0 + sin(a) tr(X^T K) - cos(a) tr(X² K) + const."""
    X = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return about_axis(axis, float(np.arctan2(np.trace(X.T @ K), -np.trace(X @ X @ K))))


def fit_to_mean_pose(M, skeleton: Skeleton, frames: Motion, drivers, body_names, body_parents, body_offsets,
                     absent_local, joints, max_frames: int = 500, G: np.ndarray | None = None) -> None:
    """Turn ``M`` (B, 3, 3) in place for each body joint in ``joints`` (names; fitted in body order, parents
    first) so that its local rotation over (at most ``max_frames`` evenly spaced) frames of ``frames`` is closest
    to ``BODY_MEAN_POSE``. Joints the rig lacks are not fitted; between a fitted joint and its nearest mapped
    ancestor they take ``absent_local`` (B, 4), as ``rig_to_body`` gives them. With q that ancestor and R the
    absent joints' rotations between, the body's local rotation is R^T M_q^T G_rig[q]^T G_rig[b] M_b (the world
    turn W cancels), so only the two drivers' rotations are needed. ``G`` (N, J, 3, 3): the rig's global
    rotations in evenly spaced frames of ``frames``, when already computed (``limb_calibration.calibrate_limbs``
    hands its own on, with every joint ``mean_fit_rig_joints`` names); every (N // max_frames)-th is used."""
    pairs = _pairs(drivers, body_names, body_parents, absent_local, joints)
    if not pairs:
        return
    if G is None:
        step = max(1, frames.num_frames // max_frames)
        G, _ = forward_kinematics(frames.local_rotations[::step], frames.local_positions[::step], skeleton.parents,
                                  joints=_rig_joints(drivers, pairs))
    else:
        G = G[::max(1, len(G) // max_frames)]
    for b, (q, R) in pairs.items():
        S = np.einsum("tji,tjk->ik", G[:, drivers[q]], G[:, drivers[b]])  # sum over frames of G_q^T G_b
        K = (R.T @ M[q].T @ S @ M[b]).T @ _MEAN[b]
        aims = BODY_AIMS.get(body_names[b], ((), None))[0]
        if aims:
            bone = body_offsets[body_names.index(aims[0])]
            M[b] = M[b] @ best_twist(K, bone / np.linalg.norm(bone))
        else:
            M[b] = M[b] @ nearest_rotation(K)


def mean_fit_rig_joints(drivers, body_names, body_parents, joints) -> list[int]:
    """The rig joints whose global rotations ``fit_to_mean_pose`` reads for ``joints``."""
    return _rig_joints(drivers, _pairs(drivers, body_names, body_parents, None, joints))


def _pairs(drivers, body_names, body_parents, absent_local, joints) -> dict:
    """Body joint -> (its nearest mapped ancestor, the absent joints' rotation between; None without
    ``absent_local``), for each mapped joint of ``joints`` that has one."""
    pairs = {}
    for b in sorted(body_names.index(n) for n in joints):
        q, R = body_parents[b], np.eye(3)
        while q >= 0 and drivers[q] < 0:
            R = None if absent_local is None else _absent(absent_local, q) @ R
            q = body_parents[q]
        if drivers[b] >= 0 and q >= 0:
            pairs[b] = (q, R)
    return pairs


def _rig_joints(drivers, pairs) -> list[int]:
    return sorted({int(drivers[j]) for b, (q, _) in pairs.items() for j in (b, q)})


def _absent(absent_local, j) -> np.ndarray:
    return quat_to_rotmat(np.asarray(absent_local[j], dtype=np.float64))


_MEAN = quat_to_rotmat(np.asarray(BODY_MEAN_POSE, dtype=np.float64))
