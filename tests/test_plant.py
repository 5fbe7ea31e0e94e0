"""The sampler's foot planting (sampling/plant.py): the feet a sample plants stop sliding, on real clips, with the
legs alone, keys untouched, and only where the feet are planted."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import REAL
from kinetween.api import inbetween_clip, load_bvh, load_model
from kinetween.cli.args import Parser, add_sampler_args, sample_config
from kinetween.data.features import body_subtree, features_to_positions, motion_to_features
from kinetween.data.kinematics import global_positions
from kinetween.sampling.feet import leg_chains
from kinetween.sampling.inbetween import SampleConfig
from kinetween.sampling.plant import plant_feet

BOW = REAL / "dataset-1_bow_sad_001.bvh"
WALK = REAL / "dataset-1_walk_happy_002.bvh"
KEYS = list(range(10)) + [40]


@pytest.fixture(scope="module")
def model(one_thread):
    return load_model()


def _toe_slide(positions: np.ndarray, toes, floor: float, frames: slice, fps: float) -> float:
    """Mean ground speed (m/s) of the toes over ``frames`` where they are within 2 cm of ``floor`` (cm)."""
    p = positions[:, toes]
    step = np.linalg.norm(p[1:, :, [0, 2]] - p[:-1, :, [0, 2]], axis=-1)[frames] * fps / 100.0
    near = (p[:-1, :, 1] <= floor + 2.0)[frames]
    return float(step[near].mean())


def test_a_bow_keeps_its_feet_planted_and_its_keys(model):
    clip = load_bvh(BOW).resample(model.fps)
    [raw] = inbetween_clip(model, clip, KEYS, seed=0, config=SampleConfig(plant_feet=False))
    [out] = inbetween_clip(model, clip, KEYS, seed=0)
    toes = [model.skeleton.index(n) for n in ("Toes_L", "Toes_R")]
    truth = global_positions(clip)[:41]
    floor = truth[:, toes, 1].min()
    gap = slice(9, 40)
    real = _toe_slide(truth, toes, floor, gap, model.fps)
    before = _toe_slide(global_positions(raw), toes, floor, gap, model.fps)
    after = _toe_slide(global_positions(out), toes, floor, gap, model.fps)
    assert before > 3 * real  # the sample's own feet slide while the body bows (what this is for)
    assert after < 0.4 * before and after < 2 * real
    assert np.array_equal(out.local_rotations[KEYS], raw.local_rotations[KEYS])  # keys untouched
    assert np.array_equal(out.local_positions, raw.local_positions)  # the root's path is the model's
    changed = set(np.flatnonzero(np.abs(out.local_rotations - raw.local_rotations).max(axis=(0, 2)) > 1e-9))
    legs = {j for c in leg_chains(model.skeleton, model.layout) for j in (c.hip, c.knee, c.ankle)}
    assert changed and changed <= legs
    err = lambda m: np.linalg.norm(global_positions(m)[10:40] - truth[10:40], axis=-1).mean()  # noqa: E731
    assert err(out) < err(raw) * 1.02


def _window(model, clip, frames):
    """(1, frames, F) canonical features of the clip's first frames."""
    return torch.as_tensor(motion_to_features(clip.slice(0, frames), model.layout), dtype=torch.float32)[None]


def test_drift_under_standing_feet_is_taken_out_by_the_legs_alone(model):
    """A real standing window whose hips are made to drift sideways: the toes slide with them; planted, they stay
    where the keys put them, and only leg rotation columns of free frames changed."""
    clip = load_bvh(BOW).resample(model.fps)
    x = _window(model, clip, 24)
    N, T, F = x.shape
    keys = torch.zeros(N, T, dtype=torch.bool)
    keys[:, :4] = keys[:, -1] = True
    drifted = x.clone()
    drift = 0.6 * torch.sin(torch.linspace(0, np.pi, T))  # cm: 0 at both ends, 0.6 cm in the middle
    drifted[..., 0] += drift * (~keys[0]).float()
    sub = list(body_subtree(model.skeleton.parents, model.layout.trajectory_joint))
    toes = [sub.index(model.skeleton.index(n)) for n in ("Toes_L", "Toes_R")]

    def slide(f):
        p = features_to_positions(f.double(), model.layout, model.skeleton.parents)[0][:, toes]
        return float((p[1:, :, [0, 2]] - p[:-1, :, [0, 2]]).norm(dim=-1).sum())

    planted = plant_feet(drifted, keys, None, model.layout, model.skeleton, model.fps)
    assert slide(drifted) > 3 * slide(x)
    assert slide(planted) < 0.35 * slide(drifted)
    cols = torch.zeros(F, dtype=torch.bool)
    for c in leg_chains(model.skeleton, model.layout):
        for j in (c.hip, c.knee, c.ankle):
            k = model.layout.feature_joints.index(j)
            cols[3 + 6 * k: 9 + 6 * k] = True
    diff = (planted - drifted).abs()
    assert diff[..., ~cols].max() == 0 and diff[keys].max() == 0 and diff.max() > 1e-3
    # constrained dimensions (a partial key on the legs) are never changed
    fixed = torch.zeros(N, T, F, dtype=torch.bool)
    fixed[:, 10, cols] = True
    held = plant_feet(drifted, keys, None, model.layout, model.skeleton, model.fps, fixed)
    assert (held - drifted)[:, 10].abs().max() == 0


def test_a_walk_keeps_its_steps(model):
    """Feet that move faster than a contact are not planted: a walk's swinging toes travel as far as before."""
    clip = load_bvh(WALK).resample(model.fps)
    x = _window(model, clip, 41)
    keys = torch.zeros(1, 41, dtype=torch.bool)
    keys[:, :10] = keys[:, -1] = True
    sub = list(body_subtree(model.skeleton.parents, model.layout.trajectory_joint))
    toes = [sub.index(model.skeleton.index(n)) for n in ("Toes_L", "Toes_R")]

    def travel(f):
        p = features_to_positions(f.double(), model.layout, model.skeleton.parents)[0][:, toes]
        return (p[1:, :, [0, 2]] - p[:-1, :, [0, 2]]).norm(dim=-1)

    planted = plant_feet(x, keys, None, model.layout, model.skeleton, model.fps)
    before, after = travel(x), travel(planted)
    fast = before > 100.0 / model.fps  # over 1 m/s: not a contact
    assert fast.sum() > 10
    assert torch.allclose(after[fast].sum(), before[fast].sum(), rtol=0.05)


@pytest.mark.parametrize("field, flag", [("plant_feet", "--no-plant-feet"), ("smooth_keys", "--no-smooth-keys")])
def test_the_cli_and_the_server_can_turn_each_finishing_step_off(field, flag):
    """Planted feet and smooth keys (tests/test_smooth_keys.py): on by default, off with a flag or a request field."""
    p = Parser(prog="kinetween")
    add_sampler_args(p)
    assert getattr(sample_config(p.parse_args([])), field) is True
    assert getattr(sample_config(p.parse_args([flag])), field) is False
    from kinetween.server.inputs import sample_config as server_config
    from kinetween.server.schemas import InbetweenRequest
    assert getattr(server_config(InbetweenRequest(clip="a", keyframes="0,5")), field) is True
    assert getattr(server_config(InbetweenRequest(clip="a", keyframes="0,5", **{field: False})), field) is False


def test_the_banded_solve_is_the_dense_solve():
    from kinetween.sampling.plant import _solve_block_tridiagonal
    g = torch.Generator().manual_seed(0)
    B, T, n = 3, 7, 9
    diag = torch.randn(B, T, n, n, generator=g, dtype=torch.float64)
    diag = diag @ diag.transpose(-1, -2) + 20 * torch.eye(n, dtype=torch.float64)
    upper = torch.randn(B, T - 1, n, n, generator=g, dtype=torch.float64)
    dense = torch.zeros(B, T * n, T * n, dtype=torch.float64)
    for t in range(T):
        dense[:, t * n:(t + 1) * n, t * n:(t + 1) * n] = diag[:, t]
        if t < T - 1:
            dense[:, t * n:(t + 1) * n, (t + 1) * n:(t + 2) * n] = upper[:, t]
            dense[:, (t + 1) * n:(t + 2) * n, t * n:(t + 1) * n] = upper[:, t].transpose(-1, -2)
    rhs = torch.randn(B, T, n, generator=g, dtype=torch.float64)
    expected = torch.linalg.solve(dense, rhs.reshape(B, -1)).reshape(B, T, n)
    assert torch.allclose(_solve_block_tridiagonal(diag, upper, rhs), expected, atol=1e-10)
