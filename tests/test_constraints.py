"""Constraints beyond whole key poses, on the shipped model: partial-body keys, a root path, planted feet
(sampling/constraints.py, sampling/feet.py), through the API, the CLI and job lists."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import REAL
from kinetween.api import inbetween_clip, load_bvh, load_model, path_from_clip, read_jobs
from kinetween.cli import main
from kinetween.data.features import facing_yaw
from kinetween.data.kinematics import forward_kinematics, global_positions
from kinetween.data.motion import Motion
from kinetween.errors import KeyframeError, KinetweenError
from kinetween.evaluation.metrics import foot_joints, foot_skating_ratio
from kinetween.sampling.constraints import (RootPath, constrained_joint_error, feature_joint_mask, joint_groups,
                                            key_feature_mask, masked_interpolation, read_path_csv)
from kinetween.sampling.feet import foot_contacts, leg_chains, two_bone_ik
from kinetween.sampling.inbetween import SampleConfig, generate, impose_keys, inbetween

WALK = REAL / "dataset-1_walk_happy_002.bvh"
KICK = REAL / "dataset-1_kick_normal_001.bvh"
RUN = REAL / "dataset-2_run_active_001.bvh"
KEYS = list(range(10)) + [25, 40]
TOL_CM = 1e-4


@pytest.fixture(scope="module")
def model(one_thread):
    return load_model()


@pytest.fixture(scope="module")
def walk15(model):
    return load_bvh(WALK).resample(model.fps)


def _poses(clip, frames):
    return Motion(clip.skeleton, clip.fps, clip.local_rotations[frames], clip.local_positions[frames])


def _yaw(m, layout):
    r, g = forward_kinematics(m.local_rotations, m.local_positions, m.skeleton.parents)
    return facing_yaw(g, r[:, layout.trajectory_joint], layout)


# --------------------------------------------------------------------------------------- whole poses unchanged

def test_whole_pose_calls_are_unchanged(model, walk15):
    """No constraint -> the pre-constraint path, bit for bit: generate + impose_keys of one window, and the
    same output for joints=None, an all-True mask and {frame: "all"}."""
    keys = list(range(10)) + [40]
    feats, frame = inbetween(model, _poses(walk15, keys), keys, num_samples=2, seed=5, return_features=True)
    from kinetween.data.features import motion_to_features

    key_feats = torch.as_tensor(motion_to_features(_poses(walk15, keys), model.layout, frame), dtype=torch.float32)
    W, F = model.window, model.layout.feature_dim
    known = torch.zeros(2, W, F)
    known[:, keys] = key_feats
    kmask = torch.zeros(W, dtype=torch.bool)
    kmask[keys] = True
    pad = torch.arange(W) >= 41
    pre = generate(model, known, kmask, pad, generator=torch.Generator().manual_seed(5))[:, :41]
    manual = impose_keys(pre, known[:, :41], kmask[:41])
    assert torch.equal(feats, manual)
    base = inbetween(model, _poses(walk15, keys), keys, seed=5, length=70)
    for joints in (np.ones((len(keys), walk15.skeleton.num_joints), dtype=bool), {40: "all"}, {}):
        other = inbetween(model, _poses(walk15, keys), keys, seed=5, length=70, joints=joints)
        assert np.array_equal(base[0].local_rotations, other[0].local_rotations)
        assert np.array_equal(base[0].local_positions, other[0].local_positions)


def test_masked_interpolation_with_whole_frames_is_interpolation(model, walk15):
    from kinetween.data.features import motion_to_features
    from kinetween.data.interpolation import interpolation

    x = torch.as_tensor(motion_to_features(walk15.slice(0, 41), model.layout))[None]
    keys = torch.zeros(1, 41, dtype=torch.bool)
    keys[0, [0, 9, 40]] = True
    a = interpolation(x, keys)
    b = masked_interpolation(x, keys[..., None].expand_as(x))
    assert torch.allclose(a, b, atol=1e-5)


# --------------------------------------------------------------------------------------- partial keys

def test_joint_groups_from_the_names(model):
    g = {k: [model.skeleton.names[j] for j in v] for k, v in joint_groups(model.skeleton, model.layout).items()}
    assert g["legs"] == ["UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"]
    assert g["arms"] == ["Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L", "Shoulder_R", "UpperArm_R",
                         "LowerArm_R", "Hand_R"]
    assert g["hands"] == ["Hand_L", "Hand_R"] and g["head"] == ["Neck", "Head"] and g["root"] == ["Hips"]
    assert g["spine"] == ["Spine", "Chest"] and g["left-leg"] == g["legs"][:4]
    assert set(g["upper-body"]) == set(g["spine"] + g["head"] + g["arms"])


@pytest.mark.parametrize("groups", ["legs,root", "arms", "upper-body", "left_leg, Hand_R"])
def test_partial_key_met_exactly_free_joints_generated(model, walk15, groups):
    [out] = inbetween(model, _poses(walk15, KEYS), KEYS, joints={25: groups}, seed=0)
    dims = key_feature_mask(walk15.skeleton, model.layout, KEYS, {25: groups})
    jm = feature_joint_mask(dims[10], walk15.skeleton, model.layout)
    assert jm.any() and not jm[list(model.layout.feature_joints)].all()
    assert constrained_joint_error(out, walk15, [25], jm[None]) < TOL_CM
    g, truth = global_positions(out), global_positions(walk15)
    assert np.abs(g[KEYS[:10] + [40]] - truth[KEYS[:10] + [40]]).max() < 1e-3  # whole keys as ever
    if groups == "legs,root":  # hips, legs and feet in world space
        world = jm.copy()
        assert np.linalg.norm(g[25, world] - truth[25, world], axis=-1).max() < TOL_CM
    # free joints of the partial frame are generated: neither the key's pose nor the interpolation's
    free = ~jm
    free[[j for j in range(len(free)) if j not in model.layout.feature_joints]] = False
    [interp] = inbetween(model, _poses(walk15, KEYS), KEYS, joints={25: groups}, method="interpolation")
    assert constrained_joint_error(interp, walk15, [25], jm[None]) < TOL_CM
    moved = np.abs(out.local_rotations[25, free] - walk15.local_rotations[25, free]).max()
    from_interp = np.linalg.norm(g[20:31] - global_positions(interp)[20:31], axis=-1).max()
    assert moved > 1e-3 and from_interp > 0.5


def test_mask_api_equals_group_names(model, walk15):
    groups = joint_groups(walk15.skeleton, model.layout)
    mask = np.ones((len(KEYS), walk15.skeleton.num_joints), dtype=bool)
    mask[10] = False
    mask[10, list(groups["arms"])] = True
    [a] = inbetween(model, _poses(walk15, KEYS), KEYS, joints=mask, seed=1)
    [b] = inbetween(model, _poses(walk15, KEYS), KEYS, joints={25: "arms"}, seed=1)
    assert np.array_equal(a.local_rotations, b.local_rotations)


@pytest.mark.parametrize("joints,needle", [
    ({25: "lgs"}, "unknown joint group 'lgs'"),
    ({26: "legs"}, "frame 26 is not a key frame"),
    ({25: ""}, "no joint group"),
    ({25: "joint_Root"}, "does not move"),
    ({k: "arms" for k in KEYS}, "whole pose"),
    (np.ones((3, 22), dtype=bool), "boolean mask"),
])
def test_bad_joint_specs_are_named(model, walk15, joints, needle):
    with pytest.raises(KeyframeError, match=needle) as e:
        inbetween(model, _poses(walk15, KEYS), KEYS, joints=joints)
    assert str(e.value).startswith("joints") and "\n" not in str(e.value)


def test_cli_partial_keys_through_a_written_file(model, walk15, tmp_path, capsys):
    out = tmp_path / "o.bvh"
    assert main(["inbetween", "--clip", str(WALK), "--keyframes", "0-9,25,40", "--joints", "25:legs,root",
                 "--out", str(out)]) == 0
    back = load_bvh(out)
    jm = np.zeros(22, dtype=bool)
    jm[[1, *joint_groups(walk15.skeleton, model.layout)["legs"]]] = True
    err = np.linalg.norm(global_positions(back)[25, jm] - global_positions(walk15)[25, jm], axis=-1).max()
    assert err < 1e-3  # through BVH's printed Euler angles


@pytest.mark.parametrize("args,needle", [
    (["--joints", "25:lgs"], "--joints: frame 25: unknown joint group 'lgs'"),
    (["--joints", "500:legs"], "--joints: frame 500 is not a key frame and past the end of the clip"),
    (["--joints", "25legs"], "--joints: cannot read '25legs'"),
    (["--joints", "25-20:legs"], "--joints: bad frame range"),
    (["--joints", "25:legs;25:arms"], "--joints: frame 25 is given twice"),
])
def test_cli_bad_groups_are_one_line_and_write_nothing(model, tmp_path, capsys, args, needle):
    out = tmp_path / "o.bvh"
    rc = main(["inbetween", "--clip", str(WALK), "--keyframes", "0-9,25,40", "--out", str(out), "--gif", *args])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and needle in err and len(err.splitlines()) == 1 and err.startswith("kinetween: error:")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------- root paths

def test_a_path_clip_on_a_skeleton_that_is_not_a_body_is_refused(model):
    """Another rig's path is followed once it maps onto the body (tests/test_on_rig.py); a skeleton without
    legs (the synthetic fixture) is refused, naming the file."""
    from kinetween.errors import RetargetError

    other = REAL.parent / "synthetic_root_positions.bvh"
    with pytest.raises(RetargetError, match=r"synthetic_root_positions\.bvh: path_from: not the model.s skeleton.*left arm: no forearm"):
        path_from_clip(model, other, length=30)


def test_path_from_a_clip_is_followed_exactly(model, walk15):
    keys = [0, 1, 2, 3]
    path = path_from_clip(model, WALK, length=60)
    [out] = inbetween(model, _poses(walk15, keys), keys, length=60, path=path, seed=0)
    g = global_positions(out)
    assert np.abs(g[:, 1, [0, 2]] - path.xz).max() < TOL_CM
    wrapped = (_yaw(out, model.layout) - path.yaw + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(wrapped).max() < 1e-6
    [free] = inbetween(model, _poses(walk15, keys), keys, length=60, seed=0)
    assert np.abs(global_positions(free)[:, 1, [0, 2]] - path.xz).max() > 10  # without the path it wanders off
    body = g[:, 2:] - g[:, 1:2]  # the body moves, not a rigid pose slid along the path
    assert np.linalg.norm(body[10:] - body[9:-1], axis=-1).mean() > 0.5


def test_path_csv_with_facing_through_the_cli(model, walk15, tmp_path):
    traj = global_positions(walk15)[:, 1]
    rows = ["frame,x,z,yaw"] + [f"{f},{traj[0, 0] + 3 * (f - 10)},{traj[0, 2] + 0.05 * (f - 10) ** 2},{2 * f}"
                                for f in range(10, 40)]
    (tmp_path / "p.csv").write_text("\n".join(rows) + "\n")
    out = tmp_path / "o.bvh"
    assert main(["inbetween", "--clip", str(WALK), "--keyframes", "0-9,40", "--path", str(tmp_path / "p.csv"),
                 "--out", str(out)]) == 0
    path = read_path_csv(tmp_path / "p.csv")
    [direct] = inbetween_clip(model, WALK, list(range(10)) + [40], path=tmp_path / "p.csv")
    g = global_positions(direct)
    assert np.abs(g[10:40, 1, [0, 2]] - path.xz).max() < TOL_CM
    wrapped = (_yaw(direct, model.layout)[10:40] - path.yaw + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(wrapped).max() < 1e-6
    back = global_positions(load_bvh(out))
    assert np.abs(back[10:40, 1, [0, 2]] - path.xz).max() < 1e-3


@pytest.mark.parametrize("text,needle", [
    ("frame,x,z\n10,1,2\n11,3\n", "p.csv:3: expected 3 or 4 values"),
    ("10,1,2\n11,1,x\n", "p.csv:2: not a number: 'x'"),
    ("10.5,1,2\n", "p.csv:1: frame must be a non-negative integer"),
    ("-1,1,2\n", "p.csv:1: frame must be a non-negative integer"),
    ("10,1,2\n10,1,3\n", "p.csv:2: frame 10 is given twice"),
    ("10,1,2,0\n11,1,2\n", "p.csv:2: expected 4 values"),
    ("10,nan,2\n", "p.csv:1: values must be finite"),
    ("frame,x,y\n10,1,2\n", "p.csv:1: header must be frame,x,z[,yaw]"),
    ("# nothing\n", "p.csv: no path rows"),
    ("10,1,2\n90,1,2\n", "--path: frame 90 is past the output's last frame 40"),
])
def test_malformed_path_files_are_one_line_and_write_nothing(model, tmp_path, capsys, text, needle):
    (tmp_path / "p.csv").write_text(text)
    out = tmp_path / "out" / "o.bvh"
    out.parent.mkdir()
    rc = main(["inbetween", "--clip", str(WALK), "--keyframes", "0-9,40", "--path", str(tmp_path / "p.csv"),
               "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and needle in err and len(err.splitlines()) == 1 and err.startswith("kinetween: error:")
    assert list(out.parent.iterdir()) == []


def test_path_arguments_conflict(tmp_path, capsys):
    rc = main(["inbetween", "--clip", str(WALK), "--keyframes", "0,40", "--path", "p.csv", "--path-from", str(WALK),
               "--out", str(tmp_path / "o.bvh")])
    assert rc == 1 and "--path or --path-from" in capsys.readouterr().err
    with pytest.raises(KeyframeError, match="twice"):
        RootPath(np.array([1, 1]), np.zeros((2, 2)))


# --------------------------------------------------------------------------------------- planted feet

def test_two_bone_ik_keeps_bone_lengths_and_meets_targets():
    rng = np.random.default_rng(0)
    n = 500
    a = rng.normal(size=(n, 3)) * 10
    b = a + np.array([0.0, -40.0, 6.0]) + rng.normal(size=(n, 3))
    c = b + np.array([0.0, -42.0, -6.0]) + rng.normal(size=(n, 3))
    target = c + rng.normal(size=(n, 3)) * 8
    R_hip, R_knee, reached = two_bone_ik(a, b, c, target, np.cross(b - a, c - b))
    b2 = a + np.einsum("nij,nj->ni", R_hip, b - a)
    c2 = b2 + np.einsum("nij,nj->ni", R_knee @ R_hip, c - b)
    l1, l2 = np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1)
    assert np.abs(np.linalg.norm(b2 - a, axis=1) - l1).max() < 1e-9
    assert np.abs(np.linalg.norm(c2 - b2, axis=1) - l2).max() < 1e-9
    assert np.allclose(R_hip @ np.swapaxes(R_hip, 1, 2), np.eye(3), atol=1e-12)
    assert np.abs(np.linalg.det(R_knee) - 1).max() < 1e-12
    reach = np.linalg.norm(target - a, axis=1)
    ok = (reach < (l1 + l2) * 0.999) & (reach > np.abs(l1 - l2) * 1.001)
    assert ok.sum() > 100 and np.abs(c2 - target)[ok].max() < 1e-9 and np.abs(c2 - reached).max() < 1e-9
    far = reach > l1 + l2  # out of reach: as far as the leg goes, toward the target
    direction = (c2 - a)[far] / np.linalg.norm((c2 - a)[far], axis=1, keepdims=True)
    want = (target - a)[far] / reach[far, None]
    assert far.any() and np.abs(direction - want).max() < 1e-6


def test_fix_feet_reduces_skating_on_real_clips_and_keeps_keys(model):
    feet = foot_joints(model.skeleton.names)
    before = after = 0.0  # skating beyond the real clip's own on the same frames (the kick's capture slides too)
    for clip_path in (WALK, KICK, RUN):
        clip = load_bvh(clip_path).resample(model.fps)
        n = min(clip.num_frames, 75)
        # sparse poses, so most of the motion is generated: with 10 context frames, or with a key in the middle, the
        # shipped model's own output hardly skates on these clips any more (its foot-contact term), and a test of
        # --fix-feet needs skating to remove; two poses at each end of the whole clip (at most 5 s) leave it some on
        # the walk (the shipped model, 68 frames: 0.026 -> 0 with --fix-feet; over 41 frames it has none; over 60,
        # 0.047 -> 0.004, one sliding frame the contact detector does not call planted)
        keys = [0, 1, n - 2, n - 1]
        # --fix-feet on the sample itself (the default sampler's own planting, sampling/plant.py, leaves it nothing
        # to remove on these clips: tests/test_plant.py)
        raw_config = SampleConfig(plant_feet=False)
        [raw] = inbetween_clip(model, clip, keys, seed=0, config=raw_config)
        [fixed] = inbetween_clip(model, clip, keys, seed=0, fix_feet=True, config=raw_config)
        g0, g1 = global_positions(raw), global_positions(fixed)
        own = foot_skating_ratio(global_positions(clip)[:n][:, feet], model.fps)
        before += max(0.0, foot_skating_ratio(g0[:, feet], model.fps) - own)
        after += max(0.0, foot_skating_ratio(g1[:, feet], model.fps) - own)
        if clip_path == WALK:  # a walk's planted feet are all found and held
            assert foot_skating_ratio(g1[:, feet], model.fps) <= own
        assert np.array_equal(fixed.local_rotations[keys], raw.local_rotations[keys])  # keys untouched
        bones = lambda g: np.linalg.norm(g[:, 1:] - g[:, list(model.skeleton.parents[1:])], axis=-1)  # noqa: E731
        assert np.abs(bones(g1) - bones(g0)).max() < 1e-9
        changed = set(np.flatnonzero(np.abs(fixed.local_rotations - raw.local_rotations).max(axis=(0, 2)) > 0))
        legs = {j for c in leg_chains(model.skeleton, model.layout) for j in (c.hip, c.knee, c.ankle)}
        assert changed <= legs
        truth = global_positions(clip)[:n]
        err0 = np.linalg.norm(g0[10:n - 1] - truth[10:n - 1], axis=-1).mean()
        err1 = np.linalg.norm(g1[10:n - 1] - truth[10:n - 1], axis=-1).mean()
        assert err1 < err0 * 1.05
    assert after < 0.7 * before and before > 0


def test_foot_contacts_on_real_motion(model, walk15):
    c = foot_contacts(walk15, model.layout)
    assert c.shape == (walk15.num_frames, 2) and 0.2 < c.mean() < 0.9  # a walk: each foot planted part of the time
    assert (c[:, 0] != c[:, 1]).any()


def test_fix_feet_keeps_a_partially_keyed_leg(model, walk15):
    [out] = inbetween(model, _poses(walk15, KEYS), KEYS, joints={25: "legs,root"}, fix_feet=True, seed=0)
    jm = feature_joint_mask(key_feature_mask(walk15.skeleton, model.layout, KEYS, {25: "legs,root"})[10],
                            walk15.skeleton, model.layout)
    assert constrained_joint_error(out, walk15, [25], jm[None]) < TOL_CM


# --------------------------------------------------------------------------------------- job lists

def test_jobs_with_constraints(model, walk15, tmp_path, capsys):
    (tmp_path / "p.csv").write_text("frame,x,z\n" + "".join(f"{f},{f * 2.0},{f * 1.5}\n" for f in range(12, 30)))
    jobs = [{"clip": str(WALK), "keyframes": "0-9,25,40", "joints": {"25": ["legs", "root"]}, "fix_feet": True,
             "out": str(tmp_path / "a.bvh")},
            {"clip": str(WALK), "keyframes": [0, 1, 40], "path": str(tmp_path / "p.csv"), "out": str(tmp_path / "b.bvh")},
            {"clip": str(WALK), "keyframes": "0,1,40", "path_from": str(RUN), "joints": "40:upper-body",
             "out": str(tmp_path / "c.bvh")}]
    (tmp_path / "jobs.json").write_text(json.dumps(jobs))
    assert main(["inbetween", "--jobs", str(tmp_path / "jobs.json")]) == 0
    err = capsys.readouterr().err  # the command's warnings: one line each
    assert "kinetween: warning: path: it starts" in err  # p.csv starts far from the walk's keys
    assert "key pose is kept" not in err and "UserWarning" not in err  # the run's path is anchored at the keys
    a = load_bvh(tmp_path / "a.bvh")
    legs = [1, *joint_groups(walk15.skeleton, model.layout)["legs"]]
    assert np.abs(global_positions(a)[25, legs] - global_positions(walk15)[25, legs]).max() < 1e-3
    b = global_positions(load_bvh(tmp_path / "b.bvh"))
    assert np.abs(b[12:30, 1, [0, 2]] - read_path_csv(tmp_path / "p.csv").xz).max() < 1e-3


@pytest.mark.parametrize("extra,needle", [
    ({"fix_feet": "yes"}, "fix_feet must be true or false"),
    ({"joints": {"x": "legs"}}, "'x' is not a frame number"),
    ({"joints": {"40": 3}}, "expected group names"),
    ({"joints": "40legs"}, "cannot read"),
    ({"path": "a.csv", "path_from": "b.bvh"}, "path or path_from"),
    ({"path": 3}, "path must be a path"),
])
def test_bad_constraint_jobs_are_refused_before_any_runs(tmp_path, extra, needle):
    jobs = [{"clip": str(WALK), "keyframes": "0,40", "out": str(tmp_path / "a.bvh"), **extra}]
    (tmp_path / "jobs.json").write_text(json.dumps(jobs))
    with pytest.raises(KinetweenError, match=needle):
        read_jobs(tmp_path / "jobs.json")
