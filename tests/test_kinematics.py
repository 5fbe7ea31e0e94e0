"""Forward kinematics against bvhio (an independent reader), numpy vs torch, gradients and bf16 autocast."""

import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import torch

with warnings.catch_warnings():  # bvhio's "import glm" warns about PyGLM's future module name
    warnings.simplefilter("ignore", PendingDeprecationWarning)
    import bvhio

from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.features import (WORLD, body_subtree, canonical_frame, features_to_globals, features_to_motion,
                                     features_to_positions, make_layout, motion_to_features)
from kinetween.data.kinematics import forward_kinematics, global_positions
from kinetween.data.rotations import euler_to_quat, quat_to_rotmat
from kinetween.evaluation.canonical import global_poses

FIXTURES = Path(__file__).parent / "fixtures"
REAL = sorted((FIXTURES / "real").glob("*.bvh"))
SYNTHETIC = [FIXTURES / "synthetic_root_positions.bvh", FIXTURES / "synthetic_all_positions.bvh"]
TOL_CM = 1e-3  # bvhio computes in float32 (glm): its error is about 1e-4 cm on these clips


def bvhio_world_positions(path, frames):
    """(len(frames), J, 3) world joint positions from bvhio, joints in file order."""
    root = bvhio.readAsHierarchy(str(path))
    joints = [j for j, _, _ in root.layout()]
    out = []
    for f in frames:
        root.loadPose(int(f))
        out.append([list(j.PositionWorld) for j in joints])
    return [j.Name for j in joints], np.array(out, dtype=np.float64)


@lru_cache(maxsize=None)
def loaded(path):
    return load_bvh(path)


def sample_frames(n):
    return sorted({0, 1, n // 3, n // 2, (2 * n) // 3, n - 1})


def fk_numpy_and_torch(m):
    g_np = global_positions(m)
    _, g_t = forward_kinematics(torch.from_numpy(m.local_rotations), torch.from_numpy(m.local_positions),
                                m.skeleton.parents)
    assert g_t.dtype == torch.float64
    return g_np, g_t.numpy()


@pytest.mark.parametrize("path", REAL + SYNTHETIC, ids=lambda p: p.name)
def test_fk_matches_bvhio(path):
    m = loaded(path)
    frames = sample_frames(m.num_frames) if path in REAL else range(m.num_frames)
    names, expected = bvhio_world_positions(path, frames)
    assert tuple(names) == m.skeleton.names
    g_np, g_t = fk_numpy_and_torch(m)
    np.testing.assert_allclose(g_np[list(frames)], expected, atol=TOL_CM)
    np.testing.assert_allclose(g_t, g_np, atol=1e-9)
    assert np.ptp(expected[..., 1]) > 1.0  # the comparison is not between two piles of zeros


@pytest.mark.parametrize("path", [REAL[0], REAL[-1]] + SYNTHETIC, ids=lambda p: p.name)
def test_bvhio_reads_what_we_write_to_the_same_positions(path, tmp_path):
    m = loaded(path)
    out = tmp_path / "written.bvh"
    save_bvh(m, out)
    frames = sample_frames(m.num_frames)
    _, expected = bvhio_world_positions(out, frames)
    np.testing.assert_allclose(global_positions(m)[frames], expected, atol=TOL_CM)


def test_fk_of_a_hand_built_chain():
    # Root at (1, 0, 0) turned 90 degrees about Z: child offset (2, 0, 0) -> world (1, 2, 0). The child turns
    # another 90 degrees (180 in all), so the grandchild's offset (0, 3, 0) points down -Y: world (1, -1, 0).
    q = euler_to_quat(np.array([[90.0, 0, 0], [90.0, 0, 0], [0.0, 0, 0]]), "ZXY")
    pos = np.array([[1.0, 0, 0], [2.0, 0, 0], [0.0, 3, 0]])
    rot, g = forward_kinematics(q, pos, (-1, 0, 1))
    np.testing.assert_allclose(g, [[1, 0, 0], [1, 2, 0], [1, -1, 0]], atol=1e-12)
    np.testing.assert_allclose(rot[2], quat_to_rotmat(euler_to_quat(np.array([180.0, 0, 0]), "ZXY")), atol=1e-12)


def test_fk_batches_and_takes_matrices():
    m = loaded(SYNTHETIC[0])
    q = np.stack([m.local_rotations, m.local_rotations[::-1]])  # (2, T, J, 4)
    p = np.stack([m.local_positions, m.local_positions[::-1]])
    rot, g = forward_kinematics(q, p, m.skeleton.parents)
    assert rot.shape == q.shape[:-1] + (3, 3) and g.shape == p.shape
    np.testing.assert_allclose(g[1, 0], global_positions(m)[-1], atol=1e-12)
    rot_m, g_m = forward_kinematics(quat_to_rotmat(q), p, m.skeleton.parents)
    np.testing.assert_allclose(g_m, g, atol=1e-12)
    np.testing.assert_allclose(rot_m, rot, atol=1e-12)


def test_torch_fk_gradcheck_on_a_tiny_chain():
    gen = torch.Generator().manual_seed(0)
    q = torch.randn(2, 4, 4, dtype=torch.float64, generator=gen)
    q = (q / q.norm(dim=-1, keepdim=True)).requires_grad_()
    p = torch.randn(2, 4, 3, dtype=torch.float64, generator=gen).requires_grad_()
    parents = (-1, 0, 1, 1)

    def fn(q, p):
        rot, pos = forward_kinematics(q, p, parents)
        return rot, pos

    assert torch.autograd.gradcheck(fn, (q, p), eps=1e-6, atol=1e-6)
    _, pos = fn(q, p)
    pos[:, 3].sum().backward()
    assert q.grad[:, 2].abs().sum() == 0  # joint 2 is a sibling branch: it cannot move joint 3
    assert q.grad[:, :2].abs().sum() > 0


def test_torch_fk_under_bf16_autocast_is_close_to_fp32():
    m = loaded(REAL[0])
    q = torch.from_numpy(m.local_rotations[:16]).float()
    p = torch.from_numpy(m.local_positions[:16]).float()
    _, ref = forward_kinematics(q, p, m.skeleton.parents)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        _, low = forward_kinematics(q, p, m.skeleton.parents)
    assert torch.isfinite(low).all()
    err = (low.float() - ref).abs().max().item()
    extent = (ref.amax(dim=(0, 1)) - ref.amin(dim=(0, 1))).max().item()
    # bf16 keeps 8 bits of mantissa: a few tenths of a per cent of a 170 cm figure, never more than 1 %.
    assert err < 0.01 * extent, (err, extent)


@pytest.mark.parametrize("path", REAL, ids=lambda p: p.name)
def test_global_poses_equal_fk_of_the_motion_the_features_describe(path):
    """canonical.global_poses (forward_kinematics from the features) against forward_kinematics of the Motion that
    features_to_motion rebuilds from the same features (local rotations as quaternions, the trajectory joint's
    transform through its parent chain): the same poses to 1e-9. In world coordinates both are also the clip's
    own poses, to the float32 precision of the features."""
    m = loaded(path)
    layout = make_layout([m])
    parents = m.skeleton.parents
    for frame in (canonical_frame(m, layout, m.num_frames // 2), WORLD):
        feats = motion_to_features(m, layout, frame)
        rot, pos = global_poses(torch.from_numpy(feats), layout, m.skeleton)
        assert rot.dtype == pos.dtype == torch.float64 and pos.shape == (m.num_frames, m.skeleton.num_joints, 3)
        rebuilt = features_to_motion(feats, layout, m.skeleton, m.fps)  # still in ``frame``'s coordinates
        g_rot, g_pos = forward_kinematics(rebuilt.local_rotations, rebuilt.local_positions, parents)
        np.testing.assert_allclose(pos.numpy(), g_pos, atol=1e-9, rtol=0)
        np.testing.assert_allclose(rot.numpy(), g_rot, atol=1e-9, rtol=0)
        # The subtree by itself, as the training losses see it.
        sub = body_subtree(parents, layout.trajectory_joint)
        b_rot, b_pos = features_to_globals(torch.from_numpy(feats).double(), layout, parents)
        assert torch.equal(b_rot, rot[:, sub]) and torch.equal(b_pos, pos[:, sub])
        torch.testing.assert_close(features_to_positions(torch.from_numpy(feats), layout, parents),
                                   pos[:, sub].float(), atol=1e-3, rtol=0)
    g_true = global_positions(m)
    np.testing.assert_allclose(pos.numpy(), g_true, atol=1e-2)
    assert np.ptp(g_true[..., 1]) > 1.0


def test_numpy_fk_of_some_joints_is_the_full_fk_on_those_and_their_ancestors_nan_elsewhere():
    m = loaded(REAL[0])
    parents = m.skeleton.parents
    full_rot, full_pos = forward_kinematics(m.local_rotations, m.local_positions, parents)
    hand = m.skeleton.index("Hand_L")
    rot, pos = forward_kinematics(m.local_rotations, m.local_positions, parents, joints=[hand])
    chain = [hand]
    while parents[chain[-1]] >= 0:
        chain.append(parents[chain[-1]])
    others = [j for j in range(m.skeleton.num_joints) if j not in chain]
    assert np.array_equal(rot[:, chain], full_rot[:, chain]) and np.array_equal(pos[:, chain], full_pos[:, chain])
    assert np.isnan(rot[:, others]).all() and np.isnan(pos[:, others]).all()
    with pytest.raises(TypeError, match="numpy"):
        forward_kinematics(torch.from_numpy(m.local_rotations), torch.from_numpy(m.local_positions), parents,
                           joints=[hand])
