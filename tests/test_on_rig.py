"""In-betweening and stitching on other rigs through the public API and the CLI (sampling/on_rig.py): the rig
goes in, the rig comes out, every key pose exact on every joint."""

from __future__ import annotations

import json

import numpy as np
import pytest

import kinetween.api as api
from kinetween.cli import main
from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.kinematics import global_positions
from kinetween.data.retarget import standing_height
from test_retarget import everything, FIXTURES, SHARED


@pytest.fixture(scope="module")
def rig():
    """The walk fixture on a Mixamo-named, Z-up, metre rig with a split spine, a twist bone, fingers, A-pose rest."""
    return everything(load_bvh(FIXTURES / "dataset-1_walk_happy_002.bvh"))


def _key_error(out, clip, keys, fps):
    src = clip.resample(fps)
    return np.abs(global_positions(out)[keys] - global_positions(src)[keys]).max() / standing_height(clip.skeleton)


@pytest.mark.parametrize("method", ["interpolation", "model"])
def test_inbetween_on_a_built_rig_keeps_every_key(model, rig, method):
    keys = list(range(10)) + [30]
    [out] = api.inbetween_clip(model, rig, keys, method=method)
    assert out.skeleton is rig.skeleton and out.num_frames == 31 and out.fps == model.fps
    assert _key_error(out, rig, keys, model.fps) <= 1e-4
    # the in-between moves: the hips travel between the keys, every joint finite
    assert np.isfinite(out.local_rotations).all() and np.isfinite(out.local_positions).all()
    hips = global_positions(out)[:, rig.skeleton.index("mixamorig:Hips")]
    assert np.linalg.norm(hips[20] - hips[9]) > 0.05  # metres


def test_inbetween_poses_and_joint_groups_on_a_rig(model, rig):
    poses = rig.resample(model.fps).slice(0, 12)
    at = list(range(11)) + [30]
    [out] = api.inbetween_poses(model, poses, at, method="interpolation", joints={30: "legs,root"})
    assert out.skeleton is rig.skeleton and out.num_frames == 31
    P, Q = global_positions(out), global_positions(poses)
    assert np.abs(P[:11] - Q[:11]).max() < 1e-6


def test_a_partial_key_on_a_rig_keys_only_its_joints(model, rig):
    """``--joints 25:legs,root`` on another rig: at frame 25 the rig's leg and root joints are the clip's exactly,
    the arms, spine and fingers are generated (they used to be copied from the key too); whole keys stay exact."""
    keys = list(range(10)) + [25, 40]
    [out] = api.inbetween_clip(model, rig, keys, joints={25: "legs,root"}, seed=0)
    assert _key_error(out, rig, list(range(10)) + [40], model.fps) <= 1e-4
    src = rig.resample(model.fps)
    names = rig.skeleton.names
    legs = [j for j, n in enumerate(names) if any(t in n for t in ("UpLeg", "Leg", "Foot", "Toe"))]
    arms = [j for j, n in enumerate(names) if any(t in n for t in ("Arm", "Hand"))]
    P, Q = global_positions(out)[25], global_positions(src)[25]
    height = standing_height(rig.skeleton)
    assert legs and np.abs(P[legs] - Q[legs]).max() / height <= 1e-4
    assert np.abs(out.local_rotations[25, arms] - src.local_rotations[25, arms]).max() > 1e-3


def test_stitch_on_a_rig_keeps_every_clip_frame(model, rig):
    a, b = rig.slice(0, 40), rig.slice(80, 135)
    out = api.stitch(model, [a, b], transition=12, method="interpolation")
    assert out.skeleton is rig.skeleton and out.num_frames == 40 + 12 + 55
    P = global_positions(out)
    assert np.abs(P[:40] - global_positions(a)).max() < 1e-6
    # B is moved by its placement only: its shape (relative to its hips) is exact
    h = rig.skeleton.index("mixamorig:Hips")
    rel_out = P[52:] - P[52:, h:h + 1]
    rel_b = global_positions(b) - global_positions(b)[:, h:h + 1]
    assert np.abs(np.linalg.norm(rel_out, axis=-1) - np.linalg.norm(rel_b, axis=-1)).max() < 1e-6


def test_cli_map_and_inbetween_with_a_map_file(rig, tmp_path, capsys):
    clip = tmp_path / "rig.bvh"
    save_bvh(rig, clip)
    mp = tmp_path / "map.json"
    assert main(["map", str(clip), "--out", str(mp)]) == 0
    text = capsys.readouterr().out
    assert "Spine       <- mixamorig:Spine, SpineMid" in text and "unmapped (5" in text and "Z-up" in text
    assert json.loads(mp.read_text())["body"]["Head"] == ["mixamorig:Head"]
    out = tmp_path / "o.bvh"
    assert main(["inbetween", "--clip", str(clip), "--keyframes", "0-9,30", "--method", "interpolation",
                 "--map", str(mp), "--out", str(out)]) == 0
    got = load_bvh(out)
    assert sorted(got.skeleton.names) == sorted(rig.skeleton.names)
    d = json.loads(mp.read_text())
    d["body"]["Head"] = ["nope"]
    d["rig_joints"].append("nope")
    mp.write_text(json.dumps(d))
    assert main(["inbetween", "--clip", str(clip), "--keyframes", "0-9,30", "--method", "interpolation",
                 "--map", str(mp), "--out", str(tmp_path / "p.bvh")]) == 1
    err = capsys.readouterr().err
    assert "nope" in err and err.count("\n") == 1 and not (tmp_path / "p.bvh").exists()


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data is not here")
@pytest.mark.parametrize("folder", ["cmu_salsa", "cmu_131", "reactidle"])
def test_real_rigs_through_the_cli(folder, tmp_path):
    files = sorted((SHARED / folder).glob("*.bvh"))
    if not files:
        pytest.skip(f"no BVH in {folder}")
    out = tmp_path / "o.bvh"
    assert main(["inbetween", "--clip", str(files[0]), "--keyframes", "0-9,25", "--method", "interpolation",
                 "--out", str(out)]) == 0
    clip, got = load_bvh(files[0]), load_bvh(out)
    order = [got.skeleton.names.index(n) for n in clip.skeleton.names]
    src = clip.resample(got.fps)
    keys = list(range(10)) + [25]
    err = np.abs(global_positions(got)[keys][:, order] - global_positions(src)[keys]).max()
    assert err / standing_height(clip.skeleton) <= 1e-4


def test_jobs_and_requests_carry_the_map_and_reference_frame(model, rig, tmp_path, capsys):
    """A --jobs list names a map file and a reference frame per job; --map on the command line is the default of
    the jobs that name none; a job whose reference frame is outside the clip fails naming the job, nothing
    written."""
    clip, mp = tmp_path / "rig.bvh", tmp_path / "map.json"
    save_bvh(rig, clip)
    assert main(["map", str(clip), "--out", str(mp)]) == 0
    jobs = [{"clip": str(clip), "keyframes": "0-9,30", "out": str(tmp_path / "a.bvh"), "reference_frame": 0},
            {"clip": str(clip), "keyframes": "0-4,20", "out": str(tmp_path / "b.bvh"), "map": str(mp)}]
    (tmp_path / "jobs.json").write_text(json.dumps(jobs))
    assert main(["inbetween", "--jobs", str(tmp_path / "jobs.json"), "--method", "interpolation",
                 "--map", str(mp)]) == 0
    for name, keys in (("a.bvh", list(range(10)) + [30]), ("b.bvh", list(range(5)) + [20])):
        got = load_bvh(tmp_path / name)
        order = [got.skeleton.names.index(n) for n in rig.skeleton.names]
        src = rig.resample(got.fps)
        err = np.abs(global_positions(got)[keys][:, order] - global_positions(src)[keys]).max()
        assert err / standing_height(rig.skeleton) <= 1e-4
    capsys.readouterr()
    jobs[1]["reference_frame"] = 10**6
    jobs[0]["out"], jobs[1]["out"] = str(tmp_path / "c.bvh"), str(tmp_path / "d.bvh")
    (tmp_path / "jobs.json").write_text(json.dumps(jobs))
    assert main(["inbetween", "--jobs", str(tmp_path / "jobs.json"), "--method", "interpolation"]) == 1
    err = capsys.readouterr().err
    assert "job 2: reference_frame: 1000000 is outside" in err and err.count("\n") == 1
    assert not (tmp_path / "c.bvh").exists() and not (tmp_path / "d.bvh").exists()
    # the request every entry point builds carries them to run_inbetween
    [res] = api.run_inbetween(model, [api.InbetweenRequest(clip=rig, keyframes="0-9,30", method="interpolation",
                                                           map=json.loads(mp.read_text()), reference_frame=0)])
    assert res.motions[0].skeleton is rig.skeleton


def test_the_same_keys_give_the_same_motion_from_a_clip_or_its_pose_frames(model, rig):
    """The editor sends a clip's key frames as ``pose_frames`` + ``at``; retargeting then calibrates the rig from the
    whole clip (floor, up axis, elbows and knees, feet), as ``inbetween_clip`` does, so the answer is the same. From
    the key poses alone (``inbetween_poses`` without ``rig_from``) the calibration sees only those frames."""
    keys = [0, 19]
    [from_clip] = api.inbetween_clip(model, rig, keys, seed=3)
    [res] = api.run_inbetween(model, [api.InbetweenRequest(poses=rig, pose_frames=keys, at=keys, seed=3)])
    assert np.abs(global_positions(res.motions[0]) - global_positions(from_clip)).max() < 1e-9
    poses = rig.resample(model.fps)
    poses = poses.with_frames(poses.local_rotations[keys], poses.local_positions[keys], model.fps)
    [alone] = api.inbetween_poses(model, poses, keys, seed=3)
    assert _key_error(alone, rig, keys, model.fps) <= 1e-4  # keys exact either way
