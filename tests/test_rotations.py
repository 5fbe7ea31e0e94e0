"""Rotation conversions against independent numpy formulas, round trips, batching, numpy/torch parity."""

import numpy as np
import pytest
import torch

from kinetween.data import rotations as R

ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def elementary(axis: str, angle_deg: np.ndarray) -> np.ndarray:
    """(...,) degrees -> (..., 3, 3) rotation about one axis, written out by hand."""
    a = np.deg2rad(angle_deg)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    rows = {"X": [[o, z, z], [z, c, -s], [z, s, c]],
            "Y": [[c, z, s], [z, o, z], [-s, z, c]],
            "Z": [[c, -s, z], [s, c, z], [z, z, o]]}[axis]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def intrinsic(order: str, angles_deg: np.ndarray) -> np.ndarray:
    """Intrinsic Euler as BVH means it: "ZXY" -> Rz @ Rx @ Ry."""
    m = elementary(order[0], angles_deg[..., 0])
    for k in (1, 2):
        m = m @ elementary(order[k], angles_deg[..., k])
    return m


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """XYZW unit quaternion -> matrix, the textbook formula."""
    x, y, z, w = np.moveaxis(q, -1, 0)
    rows = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def random_angles(rng, n=64):
    """Principal-range angles: first and last in (-180, 180), middle in (-90, 90), away from the edges."""
    a = rng.uniform(-175, 175, size=(n, 3))
    a[:, 1] = rng.uniform(-85, 85, size=n)
    return a


def random_quats(rng, n=64):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_elementary_rotations_follow_the_right_hand_rule():
    # Guards the reference itself: +90 degrees about Z takes +X to +Y, about X takes +Y to +Z, about Y +Z to +X.
    np.testing.assert_allclose(elementary("Z", np.array(90.0)) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(elementary("X", np.array(90.0)) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(elementary("Y", np.array(90.0)) @ [0, 0, 1], [1, 0, 0], atol=1e-15)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_to_rotmat_and_quat_match_composed_elementary_rotations(order, rng):
    angles = rng.uniform(-400, 400, size=(50, 3))  # beyond +-360 too
    expected = intrinsic(order, angles)
    np.testing.assert_allclose(R.euler_to_rotmat(angles, order), expected, atol=1e-12)
    q = R.euler_to_quat(angles, order)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(quat_matrix(q), expected, atol=1e-12)


def test_bvh_order_zxy_is_rz_rx_ry_not_its_reverse():
    a = np.array([30.0, 40.0, 50.0])
    m = R.euler_to_rotmat(a, "ZXY")
    np.testing.assert_allclose(m, elementary("Z", a[0]) @ elementary("X", a[1]) @ elementary("Y", a[2]), atol=1e-14)
    assert not np.allclose(m, elementary("Y", a[2]) @ elementary("X", a[1]) @ elementary("Z", a[0]), atol=1e-3)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_round_trips(order, rng):
    angles = random_angles(rng)
    np.testing.assert_allclose(R.rotmat_to_euler(R.euler_to_rotmat(angles, order), order), angles, atol=1e-9)
    np.testing.assert_allclose(R.quat_to_euler(R.euler_to_quat(angles, order), order), angles, atol=1e-9)
    # Any rotation, gimbal lock included, comes back as some angles that give the same matrix.
    q = np.concatenate([random_quats(rng), R.euler_to_quat(np.array([[10.0, 90.0, 20.0], [0, -90, 45]]), order)])
    back = R.euler_to_rotmat(R.quat_to_euler(q, order), order)
    np.testing.assert_allclose(back, quat_matrix(q), atol=1e-6)


def test_quat_rotmat_rot6d_round_trips(rng):
    q = random_quats(rng)
    q_pos = np.where(q[:, 3:] < 0, -q, q)
    m = R.quat_to_rotmat(q)
    np.testing.assert_allclose(m, quat_matrix(q), atol=1e-12)
    np.testing.assert_allclose(R.rotmat_to_quat(m), q_pos, atol=1e-12)
    six = R.rotmat_to_rot6d(m)
    assert six.shape == (64, 6)
    np.testing.assert_array_equal(six.reshape(64, 3, 2), m[:, :, :2])  # the first two columns
    np.testing.assert_allclose(R.rot6d_to_rotmat(six), m, atol=1e-12)
    np.testing.assert_allclose(R.quat_to_rot6d(q), six, atol=1e-12)
    np.testing.assert_allclose(R.rot6d_to_quat(six), q_pos, atol=1e-12)
    np.testing.assert_allclose(R.quat_to_axis_angle(R.axis_angle_to_quat(R.quat_to_axis_angle(q))),
                               R.quat_to_axis_angle(q), atol=1e-12)


def test_rot6d_of_any_six_numbers_is_a_rotation(rng):
    m = R.rot6d_to_rotmat(rng.normal(size=(100, 6)) * 3)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)


def test_quat_multiply_composes_matrices_and_inverse_undoes(rng):
    a, b = random_quats(rng), random_quats(rng, 64)
    np.testing.assert_allclose(quat_matrix(R.quat_multiply(a, b)), quat_matrix(a) @ quat_matrix(b), atol=1e-12)
    ident = R.quat_multiply(a, R.quat_inverse(a))
    np.testing.assert_allclose(np.abs(ident[:, 3]), 1.0, atol=1e-12)


CONVERSIONS = [
    ("euler_to_rotmat", lambda x: R.euler_to_rotmat(x, "YZX"), 3),
    ("euler_to_quat", lambda x: R.euler_to_quat(x, "ZXY"), 3),
    ("quat_to_euler", lambda x: R.quat_to_euler(x, "XZY"), 4),
    ("quat_to_rotmat", R.quat_to_rotmat, 4),
    ("quat_to_rot6d", R.quat_to_rot6d, 4),
    ("rot6d_to_rotmat", R.rot6d_to_rotmat, 6),
    ("rot6d_to_quat", R.rot6d_to_quat, 6),
    ("axis_angle_to_quat", R.axis_angle_to_quat, 3),
]


@pytest.mark.parametrize("name,fn,width", CONVERSIONS, ids=[c[0] for c in CONVERSIONS])
def test_batched_equals_single_and_torch_equals_numpy(name, fn, width, rng):
    x = rng.normal(size=(3, 5, width))
    if width == 4:
        x /= np.linalg.norm(x, axis=-1, keepdims=True)
    if width == 3 and "euler" in name:
        x *= 60
    batched = fn(x)
    assert isinstance(batched, np.ndarray) and batched.shape[:2] == (3, 5)
    for i in range(3):
        for j in range(5):
            np.testing.assert_allclose(fn(x[i, j]), batched[i, j], atol=1e-12)
    t = fn(torch.from_numpy(x))
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float64
    np.testing.assert_allclose(t.numpy(), batched, atol=1e-12)


def test_rotmat_inputs_batch_too(rng):
    m = quat_matrix(random_quats(rng, 12)).reshape(3, 4, 3, 3)
    for fn in (R.rotmat_to_quat, R.rotmat_to_rot6d, lambda x: R.rotmat_to_euler(x, "ZYX")):
        batched = fn(m)
        np.testing.assert_allclose(fn(m[2, 1]), batched[2, 1], atol=1e-12)


def test_slerp_endpoints_and_midpoint(rng):
    a, b = random_quats(rng, 8), random_quats(rng, 8)
    np.testing.assert_allclose(np.abs((R.quat_slerp(a, b, np.zeros(8)) * a).sum(-1)), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.abs((R.quat_slerp(a, b, np.ones(8)) * b).sum(-1)), 1.0, atol=1e-9)
    axis_q = R.euler_to_quat(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 80.0]]), "XYZ")
    mid = R.quat_slerp(axis_q[0], axis_q[1], np.array(0.5))
    np.testing.assert_allclose(R.quat_to_euler(mid, "XYZ"), [0, 0, 40], atol=1e-9)


def test_fix_sign_flips_makes_neighbours_agree(rng):
    q = random_quats(rng, 20)
    flipped = R.quat_fix_sign_flips(q * rng.choice([-1, 1], size=(20, 1)))
    assert ((flipped[1:] * flipped[:-1]).sum(-1) >= 0).all()
    np.testing.assert_allclose(np.abs((flipped * q).sum(-1)), 1.0, atol=1e-12)


def _sequential_sign_fix(q):
    """LaFAN1's remove_quat_discontinuities, frame by frame: (B, T, J, 4), each q[t] against the corrected q[t-1]."""
    out = q.copy()
    for t in range(1, q.shape[1]):
        flip = np.sum(out[:, t] * out[:, t - 1], axis=-1, keepdims=True) < 0
        out[:, t] = np.where(flip, -out[:, t], out[:, t])
    return out


def test_fix_sign_flips_batched_along_any_time_axis_equals_the_sequential_loop(rng):
    q = random_quats(rng, 2 * 30 * 5).reshape(2, 30, 5, 4)
    q = q * np.where(rng.random((2, 30, 5, 1)) < 0.5, -1.0, 1.0)
    q[:, 10:] = q[:, 9:10] * np.where(rng.random((2, 20, 5, 1)) < 0.5, -1.0, 1.0)  # still, with random flips
    expected = _sequential_sign_fix(q)
    assert ((expected[:, 1:] * expected[:, :-1]).sum(-1) >= 0).all() and not np.array_equal(expected, q)
    assert np.array_equal(R.quat_fix_sign_flips(q, dim=1), expected)
    assert np.array_equal(R.quat_fix_sign_flips(q, dim=-3), expected)
    got = R.quat_fix_sign_flips(torch.from_numpy(q), dim=1)
    assert isinstance(got, torch.Tensor) and np.array_equal(got.numpy(), expected)
    moved = R.quat_fix_sign_flips(np.moveaxis(q, 1, 0), dim=0)  # time first, as gltf passes (T, J, 4)
    assert np.array_equal(np.moveaxis(moved, 0, 1), expected)
    assert np.array_equal(R.quat_fix_sign_flips(q[:, :1], dim=1), q[:, :1])  # one frame keeps its sign
    assert R.quat_fix_sign_flips(q[:, :0], dim=1).shape == (2, 0, 5, 4)


@pytest.mark.parametrize("bad", ["zxy", "XXY", "XY", "ABC"])
def test_unknown_or_lower_case_order_is_refused(bad):
    with pytest.raises(ValueError, match="Euler order"):
        R.euler_to_quat(np.zeros(3), bad)


def test_wrap_angle_into_minus_pi_pi_same_direction_numpy_and_torch():
    a = np.array([0.0, np.pi, -np.pi, 3 * np.pi / 2, -3 * np.pi / 2, 7.0, -7.0, 100.0])
    w = R.wrap_angle(a)
    assert np.all((w >= -np.pi) & (w < np.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)  # the same direction
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    np.testing.assert_allclose(w[:5], [0.0, -np.pi, -np.pi, -np.pi / 2, np.pi / 2], atol=1e-12)
    t = R.wrap_angle(torch.from_numpy(a))
    assert isinstance(t, torch.Tensor)
    np.testing.assert_allclose(t.numpy(), w, atol=1e-12)


# --------------------------------------------------------------------------------------- against roma
# roma (a test dependency only) is the reference the project's own conversions replaced: the same results to 1e-6
# on random inputs, for every Euler order, numpy and torch, float64 and float32.

roma = pytest.importorskip("roma")


def _random_tensors(rng, n=256):
    angles = torch.from_numpy(rng.uniform(-400, 400, size=(n, 3)))
    quats = torch.from_numpy(random_quats(rng, n))
    return angles, quats, roma.unitquat_to_rotmat(quats)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_conversions_match_roma(order, rng):
    angles, quats, mats = _random_tensors(rng)
    ref_q = roma.euler_to_unitquat(order, angles, degrees=True)
    got_q = R.euler_to_quat(angles, order)
    assert torch.allclose(got_q * torch.sign((got_q * ref_q).sum(-1, keepdim=True)), ref_q, atol=1e-6)
    assert torch.allclose(R.euler_to_rotmat(angles, order), roma.euler_to_rotmat(order, angles, degrees=True),
                          atol=1e-6)
    assert torch.allclose(R.quat_to_euler(quats, order), roma.unitquat_to_euler(order, quats, degrees=True),
                          atol=1e-6)
    assert torch.allclose(R.rotmat_to_euler(mats, order), roma.rotmat_to_euler(order, mats, degrees=True),
                          atol=1e-6)
    np.testing.assert_allclose(R.quat_to_euler(quats.numpy(), order),
                               roma.unitquat_to_euler(order, quats, degrees=True).numpy(), atol=1e-6)


def test_quat_matrix_6d_and_axis_angle_conversions_match_roma(rng):
    _, quats, mats = _random_tensors(rng)
    pos = torch.where(quats[:, 3:] < 0, -quats, quats)
    assert torch.allclose(R.quat_to_rotmat(quats), roma.unitquat_to_rotmat(quats), atol=1e-6)
    assert torch.allclose(R.rotmat_to_quat(mats), pos, atol=1e-6)
    ref = roma.rotmat_to_unitquat(mats)
    assert torch.allclose(R.rotmat_to_quat(mats), torch.where(ref[:, 3:] < 0, -ref, ref), atol=1e-6)
    six = torch.from_numpy(rng.normal(size=(256, 6)) * 3)
    assert torch.allclose(R.rot6d_to_rotmat(six), roma.special_gramschmidt(six.reshape(-1, 3, 2)), atol=1e-6)
    rotvec = torch.from_numpy(rng.normal(size=(256, 3)) * 2)
    rotvec[:4] = torch.tensor([[0.0, 0, 0], [1e-9, 0, 0], [0, np.pi, 0], [0, 0, -1e-4]], dtype=torch.float64)
    assert torch.allclose(R.axis_angle_to_quat(rotvec), roma.rotvec_to_unitquat(rotvec), atol=1e-6)
    assert torch.allclose(R.axis_angle_to_rotmat(rotvec), roma.rotvec_to_rotmat(rotvec), atol=1e-6)
    assert torch.allclose(R.quat_to_axis_angle(quats), roma.unitquat_to_rotvec(quats), atol=1e-6)
    other = torch.from_numpy(random_quats(rng, 256))
    assert torch.allclose(R.quat_multiply(quats, other), roma.quat_product(quats, other), atol=1e-6)
    assert torch.allclose(R.quat_inverse(quats), roma.quat_conjugation(quats), atol=1e-6)
    for w in (0.0, 0.3, 0.5, 0.9, 1.0):  # roma's steps make a leading axis: one weight at a time
        ref = roma.unitquat_slerp(quats, other, torch.tensor([w], dtype=torch.float64), shortest_arc=True)[0]
        got = R.quat_slerp(quats, other, torch.full((256,), w, dtype=torch.float64))
        assert torch.allclose(got * torch.sign((got * ref).sum(-1, keepdim=True)), ref, atol=1e-6)


def test_float32_tensors_stay_float32_and_match_roma(rng):
    _, quats, _ = _random_tensors(rng)
    q32 = quats.float()
    m = R.quat_to_rotmat(q32)
    assert m.dtype == torch.float32 and R.rotmat_to_quat(m).dtype == torch.float32
    assert torch.allclose(R.rot6d_to_rotmat(R.rotmat_to_rot6d(m)), roma.special_gramschmidt(m[..., :2]), atol=1e-6)
    assert torch.allclose(R.quat_to_euler(q32, "ZXY"), roma.unitquat_to_euler("ZXY", q32, degrees=True), atol=1e-3)


def test_numpy_callers_never_import_torch():
    import subprocess
    import sys

    code = ("import sys, numpy as np\nfrom kinetween.data import rotations as R\n"
            "q = R.euler_to_quat(np.ones((4, 3)), 'ZXY'); m = R.quat_to_rotmat(q)\n"
            "R.rotmat_to_euler(m, 'XYZ'); R.rot6d_to_quat(R.quat_to_rot6d(q)); R.quat_slerp(q, q, np.ones(4))\n"
            "R.quat_multiply(q, R.quat_inverse(q)); R.quat_to_axis_angle(q); R.quat_fix_sign_flips(q)\n"
            "assert 'torch' not in sys.modules, 'torch imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_yaw_to_rotmat_is_the_turn_about_up_numpy_and_torch(rng):
    a = rng.uniform(-7, 7, size=(5, 4))
    m = R.yaw_to_rotmat(a)
    assert m.shape == (5, 4, 3, 3)
    axis = np.zeros((5, 4, 3))
    axis[..., 1] = a
    np.testing.assert_allclose(m, R.axis_angle_to_rotmat(axis), atol=1e-12)
    np.testing.assert_allclose(R.yaw_to_rotmat(np.array(np.pi / 2)) @ [0, 0, 1], [1, 0, 0], atol=1e-15)  # +Z to +X
    np.testing.assert_allclose(R.yaw_to_rotmat(torch.from_numpy(a)).numpy(), m, atol=1e-12)
