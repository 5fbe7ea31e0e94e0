"""Tests for kinetween.evaluation.metrics: each checks a known value or an ordering that a wrong formula breaks."""

import re
from pathlib import Path

import numpy as np
import pytest

from kinetween.errors import KinetweenError
from kinetween.evaluation import metrics as M

FIXTURES = Path(__file__).parent / "fixtures"


def _random_quats(rng, shape):
    q = rng.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# ---------------------------------------------------------------- LaFAN1 metrics

def test_identical_sequences_score_zero():
    rng = np.random.default_rng(0)
    q = _random_quats(rng, (2, 12, 5))
    p = rng.normal(size=(2, 12, 5, 3)) * 50
    assert M.l2q(q, q) == 0.0
    assert M.l2p(p, p, p.mean(axis=(0, 1)), p.std(axis=(0, 1))) == 0.0
    x = rng.normal(size=(2, 12, 7))
    assert M.npss(x, x) == 0.0
    assert M.npss(x, x, spectrum="rfft") == 0.0


def test_l2q_ignores_quaternion_sign():
    rng = np.random.default_rng(1)
    q = _random_quats(rng, (3, 10, 4))
    assert M.l2q(-q, q) == pytest.approx(0.0, abs=1e-12)
    flips = np.where(rng.random((3, 10, 4, 1)) < 0.5, -1.0, 1.0)      # random per-frame flips, both sides
    assert M.l2q(q * flips, q * flips[:, ::-1]) == pytest.approx(0.0, abs=1e-12)


def test_l2q_known_value():
    theta = 0.7
    truth = np.zeros((2, 6, 3, 4))
    truth[..., 3] = 1.0
    pred = truth.copy()
    pred[:, :, 0] = [np.sin(theta / 2), 0.0, 0.0, np.cos(theta / 2)]  # one joint off by theta about x
    expected = 2 * np.sin(theta / 4)                                  # |(sin t/2, 0, 0, cos t/2 - 1)|
    assert M.l2q(pred, truth) == pytest.approx(expected, rel=1e-12)
    assert M.l2q(-pred, truth) == pytest.approx(expected, rel=1e-12)


def test_l2p_known_offset_and_mean_cancels():
    rng = np.random.default_rng(2)
    J, c, s = 5, 3.0, 2.0
    truth = rng.normal(size=(2, 8, J, 3)) * 30
    pred = truth + c
    std = np.full((J, 3), s)
    expected = np.sqrt(J * 3) * c / s
    assert M.l2p(pred, truth, np.zeros(3), std) == pytest.approx(expected, rel=1e-12)
    assert M.l2p(pred, truth, rng.normal(size=(J, 3)) * 100, std) == pytest.approx(expected, rel=1e-12)
    # Per-axis std: only the x offset, divided by the x std.
    pred_x = truth.copy()
    pred_x[..., 0] += c
    assert M.l2p(pred_x, truth, 0.0, np.array([4.0, 1.0, 1.0])) == pytest.approx(np.sqrt(J) * c / 4.0)


def test_l2p_rejects_bad_std_and_shapes():
    x = np.zeros((1, 4, 2, 3))
    with pytest.raises(M.MetricError):
        M.l2p(x, x, 0.0, 0.0)
    with pytest.raises(ValueError):
        M.l2p(x, x[:, :3], 0.0, 1.0)


@pytest.mark.parametrize("spectrum", ["lafan1", "rfft"])
def test_npss_orders_shift_and_frequency(spectrum):
    t = np.arange(64)
    sine = lambda f, shift=0.0: np.sin(2 * np.pi * f * (t + shift) / 64)[None, :, None]  # noqa: E731
    f0 = 3.3                                                          # non-integer: leakage makes a shift visible
    shifted = M.npss(sine(f0, 2.0), sine(f0), spectrum=spectrum)
    other = M.npss(sine(2 * f0), sine(f0), spectrum=spectrum)
    assert shifted > 0.0
    assert other > 5 * shifted                                         # a 2-frame shift is "small" next to 2x freq


def _reference_npss(gt, pred):
    """The LaFAN1 benchmark's recipe, written out step by step independently of the implementation."""
    out_num, out_den = 0.0, 0.0
    B, T, C = gt.shape
    for b in range(B):
        for c in range(C):
            g = np.real(np.fft.fft(gt[b, :, c])) ** 2
            p = np.real(np.fft.fft(pred[b, :, c])) ** 2
            emd = np.abs(np.cumsum(p / p.sum()) - np.cumsum(g / g.sum())).sum()
            out_num += emd * g.sum()
            out_den += g.sum()
    return out_num / out_den


def test_npss_matches_benchmark_recipe():
    rng = np.random.default_rng(3)
    gt = np.cumsum(rng.normal(size=(3, 20, 6)), axis=1)
    pred = gt + rng.normal(size=gt.shape) * 0.5
    assert M.npss(pred, gt) == pytest.approx(_reference_npss(gt, pred), rel=1e-10)


def test_npss_zero_power_is_finite():
    gt = np.zeros((1, 10, 2))
    pred = np.ones((1, 10, 2))
    assert np.isfinite(M.npss(pred, gt))
    gt[0, :, 0] = np.sin(np.arange(10))
    assert np.isfinite(M.npss(np.zeros_like(gt), gt)) and M.npss(np.zeros_like(gt), gt) > 0
    with pytest.raises(M.MetricError):
        M.npss(gt, gt, spectrum="welch")


# ---------------------------------------------------------------- key frames

def test_keyframe_error_only_counts_key_frames():
    truth = np.zeros((2, 10, 4, 3))
    pred = np.full_like(truth, 1000.0)                                # huge error on non-key frames
    mask = np.zeros((2, 10), dtype=bool)
    mask[:, [0, 9]] = True
    pred[mask] = [3.0, 4.0, 0.0]                                      # 5 cm
    assert M.keyframe_error(pred, truth, mask) == pytest.approx(0.05)
    assert M.keyframe_error(pred[0], truth[0], mask[0], unit_to_m=1.0) == pytest.approx(5.0)
    with pytest.raises(KinetweenError):
        M.keyframe_error(pred, truth, np.zeros((2, 10), dtype=bool))


def test_velocity_pop_zero_for_line_and_known_for_kink():
    T, k = 12, 5
    t = np.arange(T, dtype=float)
    line = np.zeros((T, 2, 3))
    line[..., 0] = (2.0 * t)[:, None]
    mask = np.zeros(T, dtype=bool)
    mask[k] = True
    assert M.velocity_pop(line, mask, fps=30) == pytest.approx(0.0, abs=1e-12)
    kink = line.copy()
    kink[k + 1:, :, 0] += 3.0 * (t[k + 1:] - k)[:, None]              # velocity jumps by 3 cm/frame after k
    assert M.velocity_pop(kink, mask, fps=30) == pytest.approx(3.0 * 30 * 0.01)
    # A key frame whose neighbours are both key frames has no pop to measure.
    assert np.isnan(M.velocity_pop(kink, np.ones(T, dtype=bool), fps=30))


# ---------------------------------------------------------------- feet

def _foot_track(speed_mps, height_cm, T=20, fps=30):
    x = np.zeros((1, T, 1, 3))
    x[..., 0] = (np.arange(T) * speed_mps * 100 / fps)[None, :, None]  # cm
    x[..., 1] = height_cm
    return x


def test_foot_skating_ratio_cases():
    assert M.foot_skating_ratio(_foot_track(1.0, 2.0), fps=30) == 1.0   # sliding on the ground
    assert M.foot_skating_ratio(_foot_track(0.0, 2.0), fps=30) == 0.0   # planted
    assert M.foot_skating_ratio(_foot_track(1.0, 30.0), fps=30) == 0.0  # moving in the air
    assert M.foot_skating_ratio(_foot_track(0.3, 2.0), fps=30) == 0.0   # slow shuffle under the threshold
    # Ground plane at 100 cm: the "on the ground" foot is now 98 cm below it (still low), the air foot 70 cm.
    assert M.foot_skating_ratio(_foot_track(1.0, 130.0), fps=30, ground_height=100.0) == 0.0
    assert M.foot_skating_ratio(_foot_track(1.0, 102.0), fps=30, ground_height=100.0) == 1.0


def test_foot_skating_ratio_mixes_feet_and_z_up():
    both = np.concatenate([_foot_track(1.0, 2.0), _foot_track(0.0, 2.0)], axis=2)   # one slides, one planted
    assert M.foot_skating_ratio(both, fps=30) == pytest.approx(0.5)
    z_up = both[..., [0, 2, 1]]
    assert M.foot_skating_ratio(z_up, fps=30, up_axis=2) == pytest.approx(0.5)
    assert M.foot_skating_ratio(both, fps=30, smooth_frames=5) == pytest.approx(0.5)


def _bvh_joint_names(path):
    return [m.group(1) for m in re.finditer(r"^\s*(?:ROOT|JOINT)\s+(\S+)", path.read_text(), re.MULTILINE)]


def test_foot_joints_on_shared_skeleton_and_other_conventions():
    names = _bvh_joint_names(FIXTURES / "real" / "dataset-1_walk_happy_002.bvh")
    idx = M.foot_joints(names)
    assert sorted(names[i] for i in idx) == ["Foot_L", "Foot_R", "Toes_L", "Toes_R"]
    assert M.foot_joints(["Hips", "LeftFoot", "RightToeBase", "l_ankle", "Spine"]) == [1, 2, 3]
    with pytest.raises(ValueError, match="Hips"):
        M.foot_joints(["Hips", "Spine", "Head"])


# ---------------------------------------------------------------- seams

def test_seam_jerk_zero_for_line_and_peaks_at_step():
    T, s, fps, dv = 60, 30, 30, 2.0
    t = np.arange(T, dtype=float)
    line = np.zeros((T, 3, 3))
    line[..., 2] = (1.5 * t)[:, None]
    res = M.seam_jerk(line, [s], fps=fps)
    assert res["peak"] == pytest.approx(0.0, abs=1e-9) and res["area"] == pytest.approx(0.0, abs=1e-9)
    step = line.copy()
    step[s:, :, 2] += dv * (t[s:] - s)[:, None]                       # velocity changes by dv cm/frame at s
    res = M.seam_jerk(step, [s], fps=fps)
    assert res["peak"] == pytest.approx(dv * fps ** 3 * 0.01)
    assert res["area"] == pytest.approx(2 * dv * fps ** 3 * 0.01 / fps)  # two non-zero samples
    far = M.seam_jerk(step, [10], fps=fps)                             # a window away from the kink sees nothing
    assert far["peak"] == pytest.approx(0.0, abs=1e-9)
    batched = M.seam_jerk(np.stack([step, line]), [s, 10], fps=fps)   # averaged over seams and sequences
    assert batched["peak"] == pytest.approx(res["peak"] / 4)
    with pytest.raises(M.MetricError):
        M.seam_jerk(step, [T + 5], fps=fps)


# ---------------------------------------------------------------- distributions

def test_fid_self_zero_and_gaussian_shift():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(4000, 4))
    assert M.fid(a, a) == pytest.approx(0.0, abs=1e-6)
    mu = np.array([1.0, -2.0, 0.5, 0.0])
    b = rng.normal(size=(4000, 4)) + mu
    assert M.fid(a, b) == pytest.approx(np.sum(mu ** 2), rel=0.05)
    assert M.fid(a, b) > 10 * M.fid(a, rng.normal(size=(4000, 4)))


def test_fid_singular_covariance_is_finite():
    a = np.zeros((10, 3))
    a[:, 0] = np.arange(10)                                           # rank-1 covariance
    assert np.isfinite(M.fid(a, a + 1.0)) and M.fid(a, a + 1.0) == pytest.approx(3.0, abs=1e-3)


def test_diversity_and_multimodality_known_values():
    assert M.diversity(np.ones((50, 8)), rng=0) == 0.0
    assert M.diversity(np.array([[0.0, 0.0], [1.0, 0.0]]), rng=0) == pytest.approx(1.0)
    simplex = np.eye(6) / np.sqrt(2)                                  # every pair exactly 1 apart
    assert M.diversity(simplex, num_pairs=300, rng=1) == pytest.approx(1.0)
    line = np.arange(40, dtype=float)[:, None]                       # E|i-j| over distinct pairs = (n+1)/3
    assert M.diversity(line, num_pairs=20000, rng=2) == pytest.approx(41 / 3, rel=0.03)
    groups = np.stack([np.zeros((5, 3)), np.full((5, 3), 7.0)])  # each condition collapses to one point
    assert M.multimodality(groups, rng=0) == 0.0
    assert M.multimodality(np.stack([simplex, simplex * 3]), num_pairs=10, rng=0) == pytest.approx(2.0)


def test_mean_and_ci95():
    mean, half = M.mean_and_ci95([1.0, 2.0, 3.0])
    assert mean == pytest.approx(2.0)
    assert half == pytest.approx(4.302652729911275 / np.sqrt(3))     # t(0.975, 2) * s / sqrt(n), s = 1
    m1, h1 = M.mean_and_ci95([5.0])
    assert m1 == 5.0 and np.isnan(h1)
    with pytest.raises(M.MetricError):
        M.mean_and_ci95([])
