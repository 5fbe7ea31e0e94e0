"""Left-right mirroring of feature windows: the training augmentation ``train.mirror_prob``.

The world is reflected in the vertical plane x = 0 (M = diag(-1, 1, 1)) and every joint swaps with its partner on
the other side (``mirror_partners``: ``_L`` <-> ``_R``, ``Left`` <-> ``Right``, ...). Reflecting a global rotation
needs one fixed matrix per joint, because a BVH does not lay out the left and right joints' local axes as mirror
images (the shipped skeleton's left forearm lies along +x of its parent, the right one along -x): the mirrored
global rotation of joint j is G'_j = M G_partner(j) Q_j, with Q_j orthogonal and det -1, so that

    local rotations  L'_j = Q_parent(j)^T L_partner(j) Q_j,   trajectory joint  G'_r = M G_r Q_r,
    trajectory position (x, y, z) -> (-x, y, z),              facing yaw -> -yaw.

``fit_mirror`` takes each Q_j from data: the orthogonal (det -1) matrix nearest the mean of
G_partner(j)^T M G_j over canonical training frames (facing +Z, so x = 0 is the body's own plane of symmetry and
the mean pose is near-symmetric), or the signed permutation that fits that mean best when it fits nearly as well
(BVH joint axes usually lie along the skeleton's). Mirroring twice is then the identity (Q_partner(j) = Q_j^T), bone
lengths are the skeleton's, and positions are the mirror of the original up to how symmetric the rest offsets are.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass

import numpy as np
import torch

from kinetween.data.features import FeatureLayout, body_subtree, features_to_globals
from kinetween.data.rotations import rot6d_to_rotmat, rotmat_to_rot6d
from kinetween.errors import ConfigError

_SIDES = [(r"_L$", "_R"), (r"_R$", "_L"), (r"\.L$", ".R"), (r"\.R$", ".L"), (r"^L_", "R_"), (r"^R_", "L_"),
          (r"Left", "Right"), (r"Right", "Left"), (r"left", "right"), (r"right", "left"), (r"LEFT", "RIGHT"),
          (r"RIGHT", "LEFT")]


def _signed_permutations() -> np.ndarray:
    """The 24 signed permutation matrices with determinant -1."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            P = np.zeros((3, 3))
            P[range(3), perm] = signs
            if np.linalg.det(P) < 0:
                out.append(P)
    return np.stack(out)


_SIGNED_PERMUTATIONS = _signed_permutations()
_REFLECT = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64))  # M: the plane x = 0


def mirror_partners(names) -> list[int]:
    """Index of each joint's partner on the other side (itself for a joint on the middle line). ConfigError naming
    a sided joint whose partner is missing."""
    index = {n: i for i, n in enumerate(names)}
    out = []
    for name in names:
        partner = name
        for pattern, repl in _SIDES:
            if re.search(pattern, name):
                partner = re.sub(pattern, repl, name, count=1)
                break
        if partner not in index:
            raise ConfigError(f"mirror: joint {name!r} has no partner {partner!r} on the other side")
        out.append(index[partner])
    return out


@dataclass(frozen=True)
class MirrorMap:
    """``slots`` (K,) feature-joint slot of each slot's partner, ``parent_slot`` (K,) (-1 for the trajectory
    joint), ``q`` (K, 3, 3) float64 the per-joint matrices Q (module docstring)."""

    slots: np.ndarray
    parent_slot: np.ndarray
    q: np.ndarray


def fit_mirror(canonical_windows: torch.Tensor, layout: FeatureLayout, names, parents,
               end_sites: dict | None = None) -> MirrorMap:
    """A MirrorMap from (N, T, F) un-normalised features canonical at one of their frames (training windows);
    ``end_sites`` (joint -> End Site offset) help pin the leaves' matrices."""
    offsets, end_sites = np.asarray(layout.local_positions, dtype=np.float64), end_sites or {}
    sub = body_subtree(parents, layout.trajectory_joint)
    missing = [names[j] for j in sub if j not in layout.feature_joints]
    if missing:
        raise ConfigError(f"mirror: joints {missing} are static in the features; mirroring needs every body joint")
    partner = mirror_partners(names)
    slot = {j: k for k, j in enumerate(layout.feature_joints)}
    order = [slot[j] for j in sub]  # features_to_globals returns subtree order
    G = features_to_globals(canonical_windows.double(), layout, parents)[0].reshape(-1, len(sub), 3, 3)
    G = G[:, np.argsort(order)]  # -> slot order
    slots = np.array([slot[partner[j]] for j in layout.feature_joints])
    A = (G[:, slots].transpose(-1, -2) @ _REFLECT @ G).mean(0)  # (K, 3, 3)
    U, _, Vt = torch.linalg.svd(A)
    D = torch.ones(len(slots), 3, dtype=torch.float64)
    D[:, 2] = torch.sign(torch.linalg.det(U @ Vt)) * -1.0  # the nearest orthogonal matrix with det -1
    q = ((U * D[:, None, :]) @ Vt).numpy()
    # BVH joint axes usually lie along the skeleton's, so Q is a signed permutation, which makes the mirror exact for
    # symmetric offsets (the mean pose of a few clips never is symmetric). Only permutations that carry each child's
    # offset onto its partner's (Q_j o_child = o_partner(child)) can be right; of those, take the best fit to the mean
    # (max trace(P^T A)) when it reaches half the continuous optimum's fit (0.9 for a joint without such offsets).
    A = A.numpy()
    fit = np.einsum("pij,kij->kp", _SIGNED_PERMUTATIONS, A)  # (K, 24)
    continuous = np.einsum("kij,kij->k", q, A)
    for k, j in enumerate(layout.feature_joints):
        pairs = [(offsets[c], offsets[partner[c]]) for c in range(len(parents)) if parents[c] == j]
        if j in end_sites and partner[j] in end_sites:
            pairs.append((np.asarray(end_sites[j]), np.asarray(end_sites[partner[j]])))
        ok = np.ones(len(_SIGNED_PERMUTATIONS), dtype=bool)
        for o, o_partner in pairs:
            ok &= np.linalg.norm(_SIGNED_PERMUTATIONS @ o - o_partner, axis=1) <= 0.05 * np.linalg.norm(o) + 0.1
        score = np.where(ok, fit[k], -np.inf)
        best = int(score.argmax())
        if score[best] >= (0.5 if pairs else 0.9) * continuous[k]:
            q[k] = _SIGNED_PERMUTATIONS[best]
    parent_slot = np.array([-1 if j == layout.trajectory_joint else slot[parents[j]] for j in layout.feature_joints])
    return MirrorMap(slots, parent_slot, q)


def mirror_features(features: np.ndarray, yaw: np.ndarray, mirror: MirrorMap):
    """(..., T, F) world (or canonical) features and (..., T) facing yaw -> the left-right mirrored motion."""
    lead = features.shape[:-1]
    K = len(mirror.slots)
    rot6d = torch.from_numpy(np.ascontiguousarray(features[..., 3:], dtype=np.float64)).reshape(*lead, K, 6)
    R = rot6d_to_rotmat(rot6d)
    q = torch.from_numpy(mirror.q)
    swapped = R[..., mirror.slots, :, :]
    root = mirror.parent_slot < 0
    parent_q = np.where(root[:, None, None], np.eye(3)[None], mirror.q[np.maximum(mirror.parent_slot, 0)])
    parent_q = torch.from_numpy(parent_q)
    out = parent_q.transpose(-1, -2) @ swapped @ q
    out[..., root, :, :] = _REFLECT @ swapped[..., root, :, :] @ q[root]
    mirrored = np.array(features, dtype=np.float64, copy=True)
    mirrored[..., 0] *= -1.0
    mirrored[..., 3:] = rotmat_to_rot6d(out).reshape(*lead, K * 6).numpy()
    return mirrored.astype(features.dtype), (-np.asarray(yaw)).astype(np.asarray(yaw).dtype)
