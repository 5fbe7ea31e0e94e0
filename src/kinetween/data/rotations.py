"""Rotation conversions, named ``source_to_target``, on batches, numpy or torch.

Glossary
- quat: unit quaternion, **XYZW** order, shape (..., 4).
- rotmat: rotation matrix (..., 3, 3); it rotates column vectors, v' = R @ v.
- euler: angles in **degrees**, shape (..., 3), one angle per axis in the order the string names them.
  An order string such as "ZXY" is *intrinsic*, as BVH means it: R = Rz(a0) @ Rx(a1) @ Ry(a2).
- rot6d: the continuous 6D representation of Zhou et al. 2019: the first two columns of the matrix,
  flattened row-major, (..., 6).
- axis_angle: axis * angle in radians (a rotation vector), (..., 3).

Every function accepts numpy arrays or torch tensors and returns the same kind. Each formula is written once,
against the few array operations numpy and torch share (``_xp`` picks the module); numpy inputs are computed in
float64, tensors keep their dtype and device. So a numpy caller (``kinetween info`` / ``convert`` / ``render``)
never imports torch. The formulas are scipy's (as roma, which the tests compare against to 1e-6, has them).
"""

from __future__ import annotations

import sys

import numpy as np

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
_AXIS = {"X": 0, "Y": 1, "Z": 2}


def is_tensor(x) -> bool:
    """Whether ``x`` is a torch tensor, without importing torch (nothing can be a tensor before it is imported)."""
    t = sys.modules.get("torch")
    return t is not None and isinstance(x, t.Tensor)


def _xp(x):
    """(module, array): torch and the tensor for a tensor, numpy and a float64 array for anything else."""
    if is_tensor(x):
        return sys.modules["torch"], x
    return np, np.asarray(x, dtype=np.float64)


def _like(xp, ref, value):
    """``value`` (an array-like) as an array of ``ref``'s kind, dtype and device."""
    if xp is np:
        return np.asarray(value, dtype=np.float64)
    return xp.as_tensor(value, dtype=ref.dtype, device=ref.device)


def _check_order(order: str) -> str:
    if order.upper() not in EULER_ORDERS or order != order.upper():
        raise ValueError(f"unknown Euler order {order!r}; expected one of {', '.join(EULER_ORDERS)}")
    return order


def _norm(xp, x):
    return xp.sqrt((x * x).sum(-1, keepdims=True))


def _cross(xp, a, b):
    a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2]
    b1, b2, b3 = b[..., 0], b[..., 1], b[..., 2]
    return xp.stack([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1], -1)


def _quat_product(xp, p, q):
    """(..., 4) XYZW p * q."""
    px, py, pz, pw = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qx, qy, qz, qw = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return xp.stack([pw * qx + qw * px + py * qz - pz * qy,
                     pw * qy + qw * py + pz * qx - px * qz,
                     pw * qz + qw * pz + px * qy - py * qx,
                     pw * qw - px * qx - py * qy - pz * qz], -1)


def euler_to_quat(angles_deg, order: str):
    """(..., 3) degrees, intrinsic ``order`` -> (..., 4) XYZW: the product of the three axis quaternions."""
    xp, a = _xp(angles_deg)
    half = xp.deg2rad(a) / 2
    s, c, zero = xp.sin(half), xp.cos(half), xp.zeros_like(half[..., 0])
    q = None
    for k, axis in enumerate(_check_order(order)):
        parts = [zero, zero, zero, c[..., k]]
        parts[_AXIS[axis]] = s[..., k]
        qk = xp.stack(parts, -1)
        q = qk if q is None else _quat_product(xp, q, qk)
    return q / _norm(xp, q)


def euler_to_rotmat(angles_deg, order: str):
    """(..., 3) degrees, intrinsic ``order`` -> (..., 3, 3)."""
    return quat_to_rotmat(euler_to_quat(angles_deg, order))


def quat_to_euler(quat, order: str):
    """(..., 4) XYZW -> (..., 3) degrees, intrinsic ``order``; in gimbal lock the third angle is 0 (scipy's rule)."""
    xp, q = _xp(quat)
    i, j, k = (_AXIS[a] for a in _check_order(order)[::-1])  # intrinsic "ABC" = extrinsic "cba"
    sign = (i - j) * (j - k) * (k - i) // 2  # +1 for an even permutation of xyz, -1 for an odd one
    w = q[..., 3]
    a, b = w - q[..., j], q[..., i] + q[..., k] * sign
    c, d = q[..., j] + w, q[..., k] * sign - q[..., i]
    second = 2 * xp.arctan2(xp.hypot(c, d), xp.hypot(a, b))
    case1 = xp.abs(second) <= 1e-7
    case2 = xp.abs(second - np.pi) <= 1e-7
    half_sum, half_diff = xp.arctan2(b, a), xp.arctan2(d, c)
    # Intrinsic: the extrinsic "third" angle is the first of the order; it takes the degenerate values, then the sign.
    first = xp.where(case1, 2 * half_sum, xp.where(case2, 2 * half_diff, half_sum + half_diff)) * sign
    third = xp.where(case1 | case2, xp.zeros_like(half_sum), half_sum - half_diff)
    out = xp.stack([first, second - np.pi / 2, third], -1)
    out = xp.where(out < -np.pi, out + 2 * np.pi, out)
    out = xp.where(out > np.pi, out - 2 * np.pi, out)
    return xp.rad2deg(out)


def rotmat_to_euler(rotmat, order: str):
    """(..., 3, 3) -> (..., 3) degrees, intrinsic ``order``."""
    return quat_to_euler(rotmat_to_quat(rotmat), order)


def quat_to_rotmat(quat):
    """(..., 4) XYZW -> (..., 3, 3)."""
    xp, q = _xp(quat)
    if xp is np:  # the components as contiguous arrays: the same products, bit for bit, in half the time
        x, y, z, w = np.ascontiguousarray(np.moveaxis(q, -1, 0))  # on a long clip (strided ones are slow)
    else:
        x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return xp.stack((x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw),
                     2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw),
                     2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2), -1).reshape(tuple(q.shape[:-1]) + (3, 3))


def rotmat_to_quat(rotmat):
    """(..., 3, 3) -> (..., 4) XYZW, with w >= 0.

    Markley's variant of Shepperd's method (J. Guidance 31(2), 2008): each of the four vectors 4 q_i q is built
    from the matrix, and the one with the largest 4 q_i^2 is normalised, so slightly non-orthonormal input still
    gives a unit quaternion."""
    xp, r = _xp(rotmat)
    a11, a12, a13 = r[..., 0, 0], r[..., 1, 0], r[..., 2, 0]  # A = R^T in Markley's notation
    a21, a22, a23 = r[..., 0, 1], r[..., 1, 1], r[..., 2, 1]
    a31, a32, a33 = r[..., 0, 2], r[..., 1, 2], r[..., 2, 2]
    cands = [xp.stack(v, -1) for v in (
        (1 + a11 - a22 - a33, a12 + a21, a13 + a31, a23 - a32),
        (a21 + a12, 1 + a22 - a33 - a11, a23 + a32, a31 - a13),
        (a31 + a13, a32 + a23, 1 + a33 - a11 - a22, a12 - a21),
        (a23 - a32, a31 - a13, a12 - a21, 1 + a11 + a22 + a33))]
    diag = xp.stack([cands[n][..., n] for n in range(4)], -1)
    best = diag.argmax(-1)[..., None]
    q = cands[3]
    for n in (2, 1, 0):
        q = xp.where(best == n, cands[n], q)
    q = q / _norm(xp, q)
    return xp.where(q[..., 3:4] < 0, -q, q)


def rotmat_to_rot6d(rotmat):
    """(..., 3, 3) -> (..., 6): the first two columns."""
    xp, r = _xp(rotmat)
    return r[..., :, :2].reshape(tuple(r.shape[:-2]) + (6,))


def rot6d_to_rotmat(rot6d):
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt (any 6 numbers with independent columns give a rotation)."""
    xp, m = _xp(rot6d)
    m = m.reshape(tuple(m.shape[:-1]) + (3, 2))
    x = m[..., 0] / _norm(xp, m[..., 0])
    y = m[..., 1] - (x * m[..., 1]).sum(-1, keepdims=True) * x
    y = y / _norm(xp, y)
    return xp.stack((x, y, _cross(xp, x, y)), -1)


def quat_to_rot6d(quat):
    """(..., 4) XYZW -> (..., 6)."""
    return rotmat_to_rot6d(quat_to_rotmat(quat))


def rot6d_to_quat(rot6d):
    """(..., 6) -> (..., 4) XYZW."""
    return rotmat_to_quat(rot6d_to_rotmat(rot6d))


def axis_angle_to_quat(rotvec):
    """(..., 3) axis * angle in radians -> (..., 4) XYZW."""
    xp, v = _xp(rotvec)
    angle = _norm(xp, v)
    return xp.concatenate([xp.sinc(angle / (2 * np.pi)) / 2 * v, xp.cos(angle / 2)], -1)  # sin(a/2)/a, a -> 0 safe


def quat_to_axis_angle(quat):
    """(..., 4) XYZW -> (..., 3) axis * angle in radians, the angle in [0, pi]."""
    xp, q = _xp(quat)
    q = xp.where(q[..., 3:4] > 0, q, -q)
    half = xp.arctan2(_norm(xp, q[..., :3]), q[..., 3:4])  # in [0, pi/2]
    return 2 / xp.sinc(half / np.pi) * q[..., :3]


def axis_angle_to_rotmat(rotvec):
    """(..., 3) axis * angle in radians -> (..., 3, 3)."""
    return quat_to_rotmat(axis_angle_to_quat(rotvec))


def yaw_to_rotmat(angle):
    """(...) radians -> (..., 3, 3): the turn by ``angle`` about +Y, the up axis (x' = cos x + sin z,
    z' = cos z - sin x), the one every yaw turn of positions and rotations uses."""
    xp, a = _xp(angle)
    c, s, one, zero = xp.cos(a), xp.sin(a), xp.ones_like(a), xp.zeros_like(a)
    return xp.stack([c, zero, s, zero, one, zero, -s, zero, c], -1).reshape(tuple(a.shape) + (3, 3))


def quat_multiply(q1, q2):
    """(..., 4) x (..., 4) -> (..., 4): the rotation q1 after q2 (q1 * q2); a tensor if either is one."""
    xp, a = _xp(q2 if is_tensor(q2) and not is_tensor(q1) else q1)
    a, b = _like(xp, a, q1), _like(xp, a, q2)
    a, b = xp.broadcast_tensors(a, b) if xp is not np else np.broadcast_arrays(a, b)
    return _quat_product(xp, a, b)


def quat_inverse(quat):
    """(..., 4) -> (..., 4) conjugate (inverse of a unit quaternion)."""
    xp, q = _xp(quat)
    return xp.concatenate([-q[..., :3], q[..., 3:]], -1)


def quat_slerp(q0, q1, weight):
    """Spherical interpolation along the shorter arc. q0, q1 (..., 4); weight (...) in [0, 1] broadcastable."""
    xp, t0 = _xp(q0)
    t1, w = _like(xp, t0, q1), _like(xp, t0, weight)
    dot = (t0 * t1).sum(-1, keepdims=True)
    t1 = xp.where(dot < 0, -t1, t1)
    dot = xp.abs(dot)
    dot = xp.where(dot > 1.0, xp.ones_like(dot), dot)
    theta = xp.arccos(dot)
    sin_theta = xp.sin(theta)
    w = w[..., None] if w.ndim == t0.ndim - 1 else w
    small = sin_theta < 1e-6
    safe = xp.where(small, xp.ones_like(sin_theta), sin_theta)
    a = xp.where(small, 1 - w, xp.sin((1 - w) * theta) / safe)
    b = xp.where(small, w, xp.sin(w * theta) / safe)
    out = a * t0 + b * t1
    return out / _norm(xp, out)


def wrap_angle(angle):
    """Angles (radians, numpy or torch, any shape) wrapped to [-pi, pi): the yaw convention of the features."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def quat_fix_sign_flips(quat, dim: int = 0):
    """(..., 4) quaternions, ``dim`` the time axis -> the same rotations with q[t] negated where needed so that
    dot(q[t], q[t-1]) >= 0 along time (LaFAN1's ``remove_quat_discontinuities``); the first frame keeps its sign.

    Batched over every other axis. Each frame's sign is the product of the flips before it (measured on the
    input), so a cumulative product replaces the sequential loop.
    """
    xp, q = _xp(quat)
    q = xp.moveaxis(q, dim, 0)
    step = xp.where((q[1:] * q[:-1]).sum(-1, keepdims=True) < 0, -1.0, 1.0)  # (T-1, ..., 1)
    ones = xp.ones_like(q[:1, ..., :1])
    sign = xp.concatenate([ones, xp.cumprod(step.to(q.dtype) if xp is not np else step, 0)])
    return xp.moveaxis(q * sign, 0, dim)
