"""Training on clips of other rigs (issues 27 / 28): each second of motion drawn alike whatever the clip's frame
rate (``train.balance_phases``), fine-tuning that keeps the checkpoint's normaliser and residual scale
(``train.keep_init_scales``), and the hands' twist moved into the forearms of retargeted training clips
(``limb_calibration.forearm_twist``). Real fixture clips."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from conftest import tiny_config
from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.dataset import load_dataset, phase_balanced_weights
from kinetween.data.kinematics import forward_kinematics, global_positions
from kinetween.data.limb_calibration import forearm_twist
from kinetween.data.motion import Motion
from kinetween.data.prepare import prepare
from kinetween.data.rotations import quat_multiply
from kinetween.training.loop import train

REAL = Path(__file__).parent / "fixtures" / "real"
FAST = "zz_walk_at_60fps_3"  # a name the split rule puts in train (with these five clips)


@pytest.fixture(scope="module")
def mixed_fps(tmp_path_factory) -> Path:
    """The fixture clips (30 fps) and the walk again at 60 fps."""
    src = tmp_path_factory.mktemp("src")
    for p in REAL.glob("*.bvh"):
        shutil.copy(p, src / p.name)
    save_bvh(load_bvh(REAL / "dataset-1_walk_happy_002.bvh").resample(60.0), src / f"{FAST}.bvh")
    out = tmp_path_factory.mktemp("ds") / "ds"
    prepare(src, out, workers=1, progress=False)
    return out


def test_every_second_of_motion_is_drawn_alike_whatever_the_frame_rate(mixed_fps):
    ds = load_dataset(mixed_fps)
    clips, seq_clip = ds.meta["clips"], ds.arrays["sequence_clip"]
    rows = ds.windows("train")  # every phase of a clip trains (validation and test keep phase 0 only)
    w = phase_balanced_weights(ds, "train")
    assert np.isclose(w.sum(), 1.0)
    fast = np.array([Path(clips[seq_clip[s]]["path"]).stem == FAST for s in rows[:, 0]])
    phases = np.array([(seq_clip == seq_clip[s]).sum() for s in rows[:, 0]])
    assert fast.any() and set(phases[fast]) == {4} and set(phases[~fast]) == {2}  # 60 -> 15 fps: 4; 30 -> 15: 2
    assert np.allclose(w * phases, (w * phases)[0])  # a window weighs 1 / its clip's phases
    assert np.isclose(w[fast][0] * 2, w[~fast][0])


def test_fine_tuning_keeps_the_checkpoints_scales_when_asked(tiny_checkpoint, mixed_fps, tmp_path):
    init = json.loads((tiny_checkpoint / "config.json").read_text())["data"]
    new_stats = load_dataset(mixed_fps).normalizer.to_json()
    assert not np.allclose(new_stats["std"], init["normalizer"]["std"])  # the 60 fps copy moves the statistics
    for keep in (True, False):
        cfg = tiny_config(steps=4, eval_every=2, keep_init_scales=keep, balance_phases=True)
        train(cfg, mixed_fps, tmp_path / str(keep), progress=False, init_from=tiny_checkpoint, stop_after=2)
        train(cfg, mixed_fps, tmp_path / str(keep), progress=False, resume=True)  # a resumed run keeps them too
        saved = json.loads((tmp_path / str(keep) / "last" / "config.json").read_text())["data"]
        same = np.allclose(saved["normalizer"]["std"], init["normalizer"]["std"]) and \
            np.allclose(saved["residual_scale"], init["residual_scale"])
        assert same == keep
        if not keep:
            assert np.allclose(saved["normalizer"]["std"], new_stats["std"])


def test_forearm_twist_moves_the_hands_twist_into_the_forearm():
    walk = load_bvh(REAL / "dataset-1_walk_happy_002.bvh").slice(0, 40)
    sk = walk.skeleton
    h, f = sk.index("Hand_L"), sk.index("LowerArm_L")
    axis = walk.local_positions[0, h] / np.linalg.norm(walk.local_positions[0, h])
    angle = np.radians(50.0) * np.sin(np.linspace(0, 3, walk.num_frames))
    twist = np.concatenate([np.sin(angle / 2)[:, None] * axis, np.cos(angle / 2)[:, None]], axis=1)
    rot = walk.local_rotations.copy()
    rot[:, h] = np.asarray(quat_multiply(twist, rot[:, h]))  # a rig whose hand carries a pronation
    rig_like = Motion(sk, walk.fps, rot, walk.local_positions)
    out = forearm_twist(rig_like)
    assert np.abs(global_positions(out) - global_positions(rig_like)).max() < 1e-9
    G0, _ = forward_kinematics(rig_like.local_rotations, rig_like.local_positions, sk.parents)
    G1, _ = forward_kinematics(out.local_rotations, out.local_positions, sk.parents)
    assert np.abs(G0[:, h] - G1[:, h]).max() < 1e-9  # the hand points and turns as it did
    assert np.abs(out.local_rotations[:, h, :3] @ axis).max() < 1e-9  # no twist left about the hand's bone
    untouched = [j for j in range(sk.num_joints) if j not in (h, f, sk.index("Hand_R"), sk.index("LowerArm_R"))]
    assert np.array_equal(out.local_rotations[:, untouched], rig_like.local_rotations[:, untouched])
