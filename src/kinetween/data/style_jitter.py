"""Style jitter: each training window's trunk, neck, head, collars and upper arms turned by a constant random
rotation over the whole window (``train.style_jitter_deg``), so that the model sees postures its actors never held
— a trunk that leans more, collars raised, arms held forward — as other actors and rigs have them (the CMU rigs'
walks lean 7-13 degrees and hold the arms 22-26 degrees forward: docs/results/cmu_walk_features.md).

A constant turn of a joint's local rotation (R -> Q R, Q about a random axis by an angle ~ N(0, std)) moves its
subtree with it and nothing else: the legs, the hips and the root path stay, so the feet keep their contacts, and
the positions the losses read follow from the rotations (forward kinematics). On the features: the 6D rotation
columns of those joints (the first two columns of each local rotation matrix, ``rotations.rotmat_to_rot6d``) are
multiplied by Q. Off (0) by default: the paper has no such augmentation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinetween.data.rotations import axis_angle_to_rotmat
from kinetween.errors import ConfigError

STYLE_JOINTS = ("Spine", "Chest", "Neck", "Head", "Shoulder_L", "Shoulder_R", "UpperArm_L", "UpperArm_R")


@dataclass(frozen=True)
class StyleJitter:
    columns: np.ndarray  # (n, 6) feature columns of each jittered joint's 6D rotation
    std_deg: float


def style_jitter(dataset, std_deg: float) -> StyleJitter:
    """The jitter of ``dataset``'s feature layout (its skeleton must name STYLE_JOINTS: the model's body)."""
    names, joints = dataset.skeleton.names, list(dataset.layout.feature_joints)
    missing = [n for n in STYLE_JOINTS if n not in names or names.index(n) not in joints]
    if missing:
        raise ConfigError(f"train.style_jitter_deg: {dataset.path}: the skeleton's features have no "
                          f"{', '.join(missing)} (the jitter turns the body's trunk, collars and upper arms)")
    slots = [joints.index(names.index(n)) for n in STYLE_JOINTS]
    return StyleJitter(np.asarray([[3 + 6 * s + k for k in range(6)] for s in slots], dtype=np.int64), float(std_deg))


def draw_turns(jitter: StyleJitter, batch: int, rng: np.random.Generator) -> np.ndarray:
    """(batch, n, 3, 3) one random turn per window and jittered joint: a uniform axis, an angle ~ N(0, std)."""
    n = len(jitter.columns)
    axis = rng.normal(size=(batch, n, 3))
    axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    angle = np.radians(jitter.std_deg) * rng.normal(size=(batch, n))
    return axis_angle_to_rotmat(axis * angle[..., None])


def apply_turns(features: np.ndarray, jitter: StyleJitter, turns: np.ndarray) -> None:
    """Turn the jittered joints' 6D columns of ``features`` (B, T, D) in place by ``turns`` (B, n, 3, 3)."""
    cols = jitter.columns  # (n, 6)
    m = features[:, :, cols].reshape(features.shape[0], features.shape[1], len(cols), 3, 2)
    features[:, :, cols] = np.einsum("bnij,btnjk->btnik", turns, m).reshape(m.shape[:3] + (6,))
