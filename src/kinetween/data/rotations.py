"""Rotation conversions, named ``source_to_target``, on batches, numpy or torch.

Glossary
- quat: unit quaternion, **XYZW** order (roma's convention), shape (..., 4).
- rotmat: rotation matrix (..., 3, 3); it rotates column vectors, v' = R @ v.
- euler: angles in **degrees**, shape (..., 3), one angle per axis in the order the string names them.
  An order string such as "ZXY" is *intrinsic*, as BVH means it: R = Rz(a0) @ Rx(a1) @ Ry(a2).
  (roma's upper-case orders are intrinsic; lower-case would be extrinsic.)
- rot6d: the continuous 6D representation of Zhou et al. 2019: the first two columns of the matrix,
  flattened row-major, (..., 6).

Every function accepts numpy arrays or torch tensors and returns the same kind; numpy goes through
roma on float64 tensors so both paths share one implementation, except for the three conversions that reading,
writing and drawing BVH and glTF need (``quat_to_rotmat``, ``quat_to_euler``, ``quat_fix_sign_flips``): on numpy
they are roma's formulas written in numpy, so that ``kinetween info`` / ``convert`` / ``render`` never import
torch (tests check them against the torch path).
"""

from __future__ import annotations

import importlib
import sys

import numpy as np

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


class _OnFirstUse:
    """A module imported when one of its attributes is first read (then the module replaces this stand-in among
    the globals): torch and roma take 2.6 s to import, which the numpy paths never need."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr):
        module = importlib.import_module(self._name)
        globals()[self._name] = module
        return getattr(module, attr)


torch = _OnFirstUse("torch")
roma = _OnFirstUse("roma")


def is_tensor(x) -> bool:
    """Whether ``x`` is a torch tensor, without importing torch (nothing can be a tensor before it is imported)."""
    t = sys.modules.get("torch")
    return t is not None and isinstance(x, t.Tensor)


def _as_torch(x):
    if is_tensor(x):
        return x, False
    return torch.as_tensor(np.asarray(x, dtype=np.float64)), True


def _back(x: torch.Tensor, was_numpy: bool):
    return x.numpy() if was_numpy else x


def _wrap(fn):
    def wrapper(x, *args, **kwargs):
        t, was_numpy = _as_torch(x)
        return _back(fn(t, *args, **kwargs), was_numpy)

    wrapper.__name__, wrapper.__doc__ = fn.__name__, fn.__doc__
    return wrapper


def _check_order(order: str) -> str:
    if order.upper() not in EULER_ORDERS or order != order.upper():
        raise ValueError(f"unknown Euler order {order!r}; expected one of {', '.join(EULER_ORDERS)}")
    return order


@_wrap
def euler_to_rotmat(angles_deg, order: str):
    """(..., 3) degrees, intrinsic ``order`` -> (..., 3, 3)."""
    return roma.euler_to_rotmat(_check_order(order), angles_deg, degrees=True)


@_wrap
def euler_to_quat(angles_deg, order: str):
    """(..., 3) degrees, intrinsic ``order`` -> (..., 4) XYZW."""
    return roma.euler_to_unitquat(_check_order(order), angles_deg, degrees=True)


def quat_to_euler(quat, order: str):
    """(..., 4) XYZW -> (..., 3) degrees, intrinsic ``order``."""
    if not is_tensor(quat):
        return _quat_to_euler_numpy(np.asarray(quat, dtype=np.float64), _check_order(order))
    angles = roma.unitquat_to_euler(_check_order(order), quat, degrees=True)
    return torch.stack(angles, dim=-1) if isinstance(angles, (list, tuple)) else angles


def _quat_to_euler_numpy(q: np.ndarray, order: str) -> np.ndarray:
    """roma's ``unitquat_to_euler`` (after scipy) for an intrinsic Tait-Bryan ``order``, in numpy float64; in
    gimbal lock the third angle is 0, as there."""
    i, j, k = ("xyz".index(a) for a in order.lower()[::-1])  # intrinsic "ABC" = extrinsic "cba"
    sign = (i - j) * (j - k) * (k - i) // 2  # +1 for an even permutation of xyz, -1 for an odd one
    w = q[..., 3]
    a, b = w - q[..., j], q[..., i] + q[..., k] * sign
    c, d = q[..., j] + w, q[..., k] * sign - q[..., i]
    second = 2 * np.arctan2(np.hypot(c, d), np.hypot(a, b))
    case1 = np.abs(second) <= 1e-7
    case2 = np.abs(second - np.pi) <= 1e-7
    half_sum, half_diff = np.arctan2(b, a), np.arctan2(d, c)
    # Intrinsic: roma's "third" angle is the first of the order; it takes the degenerate values, then the sign.
    first = np.where(case1, 2 * half_sum, np.where(case2, 2 * half_diff, half_sum + half_diff)) * sign
    third = np.where(case1 | case2, 0.0, half_sum - half_diff)
    second = second - np.pi / 2
    out = np.stack([first, second, third], axis=-1)
    out = np.where(out < -np.pi, out + 2 * np.pi, out)
    out = np.where(out > np.pi, out - 2 * np.pi, out)
    return np.rad2deg(out)


@_wrap
def rotmat_to_euler(rotmat, order: str):
    """(..., 3, 3) -> (..., 3) degrees, intrinsic ``order``."""
    angles = roma.rotmat_to_euler(_check_order(order), rotmat, degrees=True)
    return torch.stack(angles, dim=-1) if isinstance(angles, (list, tuple)) else angles


def quat_to_rotmat(quat):
    """(..., 4) XYZW -> (..., 3, 3)."""
    if is_tensor(quat):
        return roma.unitquat_to_rotmat(quat)
    q = np.asarray(quat, dtype=np.float64)  # roma's formula (after scipy), in numpy
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return np.stack((x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw),
                     2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw),
                     2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2), axis=-1).reshape(q.shape[:-1] + (3, 3))


@_wrap
def rotmat_to_quat(rotmat):
    """(..., 3, 3) -> (..., 4) XYZW, with w >= 0."""
    q = roma.rotmat_to_unitquat(rotmat)
    return torch.where(q[..., 3:4] < 0, -q, q)


@_wrap
def rotmat_to_rot6d(rotmat):
    """(..., 3, 3) -> (..., 6): the first two columns."""
    return rotmat[..., :, :2].reshape(*rotmat.shape[:-2], 6)


@_wrap
def rot6d_to_rotmat(rot6d):
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt (any 6 numbers give a valid rotation)."""
    return roma.special_gramschmidt(rot6d.reshape(*rot6d.shape[:-1], 3, 2))


def quat_to_rot6d(quat):
    """(..., 4) XYZW -> (..., 6)."""
    return rotmat_to_rot6d(quat_to_rotmat(quat))


def rot6d_to_quat(rot6d):
    """(..., 6) -> (..., 4) XYZW."""
    return rotmat_to_quat(rot6d_to_rotmat(rot6d))


@_wrap
def axis_angle_to_quat(rotvec):
    """(..., 3) axis * angle in radians -> (..., 4) XYZW."""
    return roma.rotvec_to_unitquat(rotvec)


@_wrap
def quat_to_axis_angle(quat):
    """(..., 4) XYZW -> (..., 3) axis * angle in radians."""
    return roma.unitquat_to_rotvec(quat)


def quat_multiply(q1, q2):
    """(..., 4) x (..., 4) -> (..., 4): the rotation q1 after q2 (q1 * q2)."""
    t1, was_numpy = _as_torch(q1)
    t2, _ = _as_torch(q2)
    return _back(roma.quat_product(t1, t2), was_numpy)


@_wrap
def quat_inverse(quat):
    """(..., 4) -> (..., 4) conjugate (inverse of a unit quaternion)."""
    return roma.quat_conjugation(quat)


def quat_slerp(q0, q1, weight):
    """Spherical interpolation along the shorter arc. q0, q1 (..., 4); weight (...) in [0, 1] broadcastable."""
    t0, was_numpy = _as_torch(q0)
    t1, _ = _as_torch(q1)
    w, _ = _as_torch(weight)
    w = w.to(t0.dtype)
    dot = (t0 * t1).sum(-1, keepdim=True)
    t1 = torch.where(dot < 0, -t1, t1)
    dot = dot.abs().clamp(max=1.0)
    theta = torch.acos(dot)
    sin_theta = torch.sin(theta)
    w = w[..., None] if w.dim() == t0.dim() - 1 else w
    small = sin_theta < 1e-6
    safe = torch.where(small, torch.ones_like(sin_theta), sin_theta)
    a = torch.where(small, 1 - w, torch.sin((1 - w) * theta) / safe)
    b = torch.where(small, w, torch.sin(w * theta) / safe)
    out = a * t0 + b * t1
    out = out / out.norm(dim=-1, keepdim=True)
    return _back(out, was_numpy)


def wrap_angle(angle):
    """Angles (radians, numpy or torch, any shape) wrapped to [-pi, pi): the yaw convention of the features."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def quat_fix_sign_flips(quat, dim: int = 0):
    """(..., 4) quaternions, ``dim`` the time axis -> the same rotations with q[t] negated where needed so that
    dot(q[t], q[t-1]) >= 0 along time (LaFAN1's ``remove_quat_discontinuities``); the first frame keeps its sign.

    Batched over every other axis. Each frame's sign is the product of the flips before it (measured on the
    input), so a cumulative product replaces the sequential loop.
    """
    if not is_tensor(quat):
        q = np.moveaxis(np.asarray(quat, dtype=np.float64), dim, 0)
        step = np.where((q[1:] * q[:-1]).sum(-1, keepdims=True) < 0, -1.0, 1.0)  # (T-1, ..., 1)
        sign = np.concatenate([np.ones_like(q[:1, ..., :1]), np.cumprod(step, axis=0)])
        return np.moveaxis(q * sign, 0, dim)
    t, was_numpy = _as_torch(quat)
    t = t.movedim(dim, 0)
    dots = (t[1:] * t[:-1]).sum(-1, keepdim=True)  # (T-1, ..., 1)
    step = torch.where(dots < 0, -torch.ones_like(dots), torch.ones_like(dots))
    sign = torch.cat([torch.ones_like(t[:1, ..., :1]), torch.cumprod(step, dim=0)])
    return _back((t * sign).movedim(0, dim), was_numpy)
