"""Tests for kinetween.data.amass on synthetic files of exactly the AMASS layout (known rotations, known FK)."""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinetween.api import load_motion
from kinetween.data.amass import (NEUTRAL_JOINTS_M, SMPL_JOINT_NAMES, SMPL_PARENTS, NeutralSkeletonWarning,
                                  load_amass)
from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.prepare import prepare
from kinetween.data.kinematics import global_positions
from kinetween.errors import AMASSError, KinetweenError

CLIP_BVH = Path(__file__).parent / "fixtures" / "real" / "dataset-2_run_active_001.bvh"
UPRIGHT = np.array([np.pi / 2, 0.0, 0.0])  # AMASS root orientation of a standing subject: model Y up -> world Z up
Z_TO_Y = Rotation.from_euler("x", -90, degrees=True).as_matrix()


def write_amass(path, poses, trans=None, fps=120.0, fps_key="mocap_framerate", betas=None, **extra):
    """An AMASS-layout npz: poses (T, 3 J) axis-angle, trans (T, 3) m, frame rate, betas (16,), gender, dmpls."""
    poses = np.asarray(poses, dtype=np.float64)
    T = len(poses)
    data = {"poses": poses, "trans": np.zeros((T, 3)) if trans is None else np.asarray(trans, dtype=np.float64),
            fps_key: np.array(fps), "betas": np.zeros(16) if betas is None else np.asarray(betas, dtype=np.float64),
            "gender": np.array("male"), "dmpls": np.zeros((T, 8))}
    data.update(extra)
    np.savez(path, **data)
    return path


def pose_frames(T=2, J=52, root=UPRIGHT, **joint_rotvecs):
    poses = np.zeros((T, J, 3))
    poses[:, 0] = root
    for name, rv in joint_rotvecs.items():
        poses[:, SMPL_JOINT_NAMES.index(name)] = rv
    return poses.reshape(T, 3 * J)


def smpl_joints_z_up(poses, trans, J_rest):
    """Independent SMPL forward kinematics (scipy rotations, 4x4 transforms): posed joint positions (T, 22, 3) in
    the AMASS Z-up world, metres. G_j = G_parent [R_j | J_j - J_parent], G_0 = [R_0 | J_0], then + trans."""
    T = len(poses)
    rv = poses[:, :66].reshape(T, 22, 3)
    out = np.zeros((T, 22, 3))
    for t in range(T):
        G = []
        for j, p in enumerate(SMPL_PARENTS):
            local = np.eye(4)
            local[:3, :3] = Rotation.from_rotvec(rv[t, j]).as_matrix()
            local[:3, 3] = J_rest[j] - (J_rest[p] if p >= 0 else 0)
            G.append(local if p < 0 else G[p] @ local)
            out[t, j] = G[j][:3, 3] + trans[t]
    return out


def load_quiet(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NeutralSkeletonWarning)
        return load_amass(path, **kw)


def test_upright_zero_pose_gives_the_rest_joints(tmp_path):
    m = load_quiet(write_amass(tmp_path / "a.npz", pose_frames()))
    assert m.skeleton.names == SMPL_JOINT_NAMES and m.skeleton.parents == SMPL_PARENTS
    assert m.fps == 120.0 and m.num_frames == 2
    g = global_positions(m)
    # SMPL turns the root about the rest pelvis J0, which stays at trans + J0 (AMASS world), so only the pelvis
    # shows the axis change; the body around it is the rest pose.
    np.testing.assert_allclose(g[:, 0], np.broadcast_to(Z_TO_Y @ NEUTRAL_JOINTS_M[0] * 100, (2, 3)), atol=1e-9)
    np.testing.assert_allclose(g - g[:, :1], np.broadcast_to((NEUTRAL_JOINTS_M - NEUTRAL_JOINTS_M[0]) * 100,
                                                             (2, 22, 3)), atol=1e-9)
    assert m.skeleton.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    assert all(c == ("Zrotation", "Xrotation", "Yrotation") for c in m.skeleton.channels[1:])


def test_zero_root_orientation_lies_along_minus_z_in_y_up(tmp_path):
    # With no root rotation the body stands along the AMASS world's Y: after Z-up -> Y-up that is -Z.
    m = load_quiet(write_amass(tmp_path / "a.npz", pose_frames(root=np.zeros(3))))
    head, foot = global_positions(m)[0, SMPL_JOINT_NAMES.index("head")], global_positions(m)[0, 10]
    np.testing.assert_allclose(global_positions(m)[0], (NEUTRAL_JOINTS_M @ Z_TO_Y.T) * 100, atol=1e-9)
    assert head[2] < foot[2] - 100 and abs(head[1] - foot[1]) < 20


def test_elbow_bent_90_degrees_moves_the_wrist(tmp_path):
    # The left forearm points along +X; 90 degrees about +Y maps (x, y, z) to (z, y, -x): +X into -Z.
    m = load_quiet(write_amass(tmp_path / "a.npz", pose_frames(left_elbow=[0, np.pi / 2, 0])))
    e, w = SMPL_JOINT_NAMES.index("left_elbow"), SMPL_JOINT_NAMES.index("left_wrist")
    forearm = (NEUTRAL_JOINTS_M[w] - NEUTRAL_JOINTS_M[e]) * 100
    got = global_positions(m)[0]
    np.testing.assert_allclose(got[e] - got[0], (NEUTRAL_JOINTS_M[e] - NEUTRAL_JOINTS_M[0]) * 100, atol=1e-9)
    np.testing.assert_allclose(got[w] - got[e], [forearm[2], forearm[1], -forearm[0]], atol=1e-9)
    assert got[w, 2] - got[e, 2] < -24  # the hand now points backwards (-Z), about 25 cm


def test_translation_z_up_to_y_up_and_centimetres(tmp_path):
    trans = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    m = load_quiet(write_amass(tmp_path / "a.npz", pose_frames(), trans=trans))
    pelvis = global_positions(m)[:, 0]
    np.testing.assert_allclose(pelvis[1] - pelvis[0], [100.0, 300.0, -200.0], atol=1e-9)  # AMASS up (z) -> y
    assert m.trajectory_joint() == 0


@pytest.mark.parametrize("J", [52, 22, 55])
def test_random_poses_match_independent_smpl_fk(tmp_path, J):
    rng = np.random.default_rng(J)
    poses = rng.normal(0, 0.4, (5, 3 * J))
    trans = rng.normal(0, 1.0, (5, 3))
    key = "mocap_frame_rate" if J == 55 else "mocap_framerate"  # the SMPL-X release's spelling
    m = load_quiet(write_amass(tmp_path / "a.npz", poses, trans, fps=60.0, fps_key=key))
    expected = smpl_joints_z_up(poses, trans, NEUTRAL_JOINTS_M) @ Z_TO_Y.T * 100
    np.testing.assert_allclose(global_positions(m), expected, atol=1e-8)
    assert m.fps == 60.0


def test_22_and_52_joint_files_agree_and_pose_may_be_3d(tmp_path):
    rng = np.random.default_rng(0)
    poses = rng.normal(0, 0.3, (4, 156))
    a = load_quiet(write_amass(tmp_path / "a.npz", poses))
    b = load_quiet(write_amass(tmp_path / "b.npz", poses[:, :66]))
    c = load_quiet(write_amass(tmp_path / "c.npz", poses.reshape(4, 52, 3)))
    for other in (b, c):
        np.testing.assert_allclose(other.local_rotations, a.local_rotations, atol=1e-12)
        np.testing.assert_allclose(other.local_positions, a.local_positions, atol=1e-12)


def fake_body_model(path, kintree_parents=None, sparse=False):
    """A body model with 52 'vertices' at the joints (J_regressor = identity, stored dense), whose first shape
    direction scales the body: beta_0 = b gives joints (1 + 0.1 b) * rest."""
    rng = np.random.default_rng(1)
    v = np.concatenate([NEUTRAL_JOINTS_M, rng.normal(0, 0.3, (30, 3))])
    shapedirs = np.zeros((52, 3, 10))
    shapedirs[:, :, 0] = 0.1 * v
    parents = list(SMPL_PARENTS) + [20] * 15 + [21] * 15 if kintree_parents is None else kintree_parents
    kintree = np.array([[4294967295] + parents[1:], list(range(52))], dtype=np.int64)
    np.savez(path, v_template=v, shapedirs=shapedirs, kintree_table=kintree, f=np.zeros((1, 3), np.int32),
             J_regressor=np.eye(52) if not sparse else np.array([None], dtype=object))
    return path


def test_body_model_with_betas_changes_bone_lengths(tmp_path):
    model = fake_body_model(tmp_path / "model.npz")
    betas = np.zeros(16)
    betas[0] = 2.0  # 16 betas in the file, 10 shape directions in the model: the first 10 are used
    npz = write_amass(tmp_path / "a.npz", pose_frames(), betas=betas)
    with warnings.catch_warnings():
        warnings.simplefilter("error", NeutralSkeletonWarning)
        m = load_amass(npz, body_model=model)
    neutral = load_quiet(npz)
    np.testing.assert_allclose(m.skeleton.offsets[1:], 1.2 * neutral.skeleton.offsets[1:], atol=1e-9)
    g = global_positions(m)[0]
    np.testing.assert_allclose(g - g[0], 1.2 * (NEUTRAL_JOINTS_M - NEUTRAL_JOINTS_M[0]) * 100, atol=1e-9)
    with pytest.warns(NeutralSkeletonWarning, match="neutral SMPL skeleton"):
        load_amass(npz)


def test_body_model_errors(tmp_path):
    npz = write_amass(tmp_path / "a.npz", pose_frames())
    bad_tree = fake_body_model(tmp_path / "tree.npz", kintree_parents=[-1] + [0] * 51)
    with pytest.raises(AMASSError, match=r"tree\.npz: key 'kintree_table'"):
        load_amass(npz, body_model=bad_tree)
    sparse = fake_body_model(tmp_path / "sparse.npz", sparse=True)
    with pytest.raises(AMASSError, match=r"sparse\.npz: key 'J_regressor': .*pickle"):
        load_amass(npz, body_model=sparse)
    with pytest.raises(AMASSError, match=r"missing\.npz: no such file"):
        load_amass(npz, body_model=tmp_path / "missing.npz")


def _malformed(tmp_path):
    good = {"poses": pose_frames(3), "trans": np.zeros((3, 3)), "mocap_framerate": np.array(120.0),
            "betas": np.zeros(16), "gender": np.array("female")}
    nan = pose_frames(3)
    nan[1, 7] = np.nan
    cases = {"poses": [dict(poses=None), dict(poses=np.zeros((3, 50))), dict(poses=nan), dict(poses=np.zeros((0, 66))),
                       dict(poses=np.array(["a", "b"]))],
             "trans": [dict(trans=None), dict(trans=np.zeros((2, 3))), dict(trans=np.full((3, 3), np.inf))],
             "mocap_framerate": [dict(mocap_framerate=None), dict(mocap_framerate=np.array(0.0)),
                                 dict(mocap_framerate=np.array([30.0, 60.0]))]}
    for key, variants in cases.items():
        for i, change in enumerate(variants):
            data = {k: v for k, v in {**good, **change}.items() if v is not None}
            path = tmp_path / f"bad_{key}_{i}.npz"
            np.savez(path, **data)
            yield path, key


def test_malformed_files_raise_a_clean_error_naming_file_and_key(tmp_path):
    n = 0
    for path, key in _malformed(tmp_path):
        with pytest.raises(AMASSError) as info:
            load_quiet(path)
        assert str(info.value).startswith(f"{path}: key '{key}'"), str(info.value)
        assert isinstance(info.value, KinetweenError)
        n += 1
    assert n == 11
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(AMASSError, match=r"text\.npz: not a readable \.npz"):
        load_quiet(tmp_path / "text.npz")
    np.savez(tmp_path / "obj.npz", poses=pose_frames(), trans=np.zeros((2, 3)), mocap_framerate=np.array(60.0),
             betas=np.array([None], dtype=object))  # an object array: np.load refuses it without pickle
    with pytest.raises(AMASSError, match=r"obj\.npz: key 'betas': .*pickle"):
        load_amass(tmp_path / "obj.npz", body_model=fake_body_model(tmp_path / "model.npz"))


def test_load_motion_dispatches_and_bvh_export_keeps_the_motion(tmp_path):
    rng = np.random.default_rng(3)
    npz = write_amass(tmp_path / "walk.npz", rng.normal(0, 0.3, (6, 156)), rng.normal(0, 1, (6, 3)), fps=30.0)
    with pytest.warns(NeutralSkeletonWarning):
        m = load_motion(npz)
    assert m.skeleton.num_joints == 22
    save_bvh(m, tmp_path / "walk.bvh")
    back = load_bvh(tmp_path / "walk.bvh")
    assert sorted(back.skeleton.names) == sorted(SMPL_JOINT_NAMES) and back.fps == 30.0
    order = [back.skeleton.index(n) for n in SMPL_JOINT_NAMES]  # BVH writes the joints depth first
    np.testing.assert_allclose(global_positions(back)[:, order], global_positions(m), atol=1e-3)  # 6 decimals


def test_prepare_reads_a_folder_of_amass_files(tmp_path):
    src = tmp_path / "amass" / "subject1"
    src.mkdir(parents=True)
    rng = np.random.default_rng(4)
    for i in range(4):  # 2 s at 120 fps, a slow random walk of the pose
        poses = pose_frames(240) + np.cumsum(rng.normal(0, 0.01, (240, 156)), axis=0)
        trans = np.cumsum(rng.normal(0, 0.005, (240, 3)), axis=0)
        write_amass(src / f"clip_{i}_poses.npz", poses, trans)
    np.savez(src / "shape.npz", betas=np.zeros(16), gender=np.array("male"))  # AMASS keeps one per subject
    with warnings.catch_warnings():
        warnings.simplefilter("error", NeutralSkeletonWarning)  # prepare uses the neutral skeleton on purpose
        summary = prepare([tmp_path / "amass"], tmp_path / "ds", fps=15.0, window=16, workers=1, progress=False)
    assert summary.files == 4 and sum(summary.clips.values()) == 4 and not summary.unreadable
    meta = json.loads((tmp_path / "ds" / "meta.json").read_text())
    assert tuple(meta["skeleton"]["names"]) == SMPL_JOINT_NAMES
    assert meta["clips"][0]["source_fps"] == 120.0 and summary.sequences["train"] >= 8  # 8 phases per clip


def test_convert_cli_reads_amass_with_a_body_model(tmp_path, capsys):
    from kinetween.cli import main

    model = fake_body_model(tmp_path / "model.npz")
    betas = np.zeros(16)
    betas[0] = 1.0
    npz = write_amass(tmp_path / "a.npz", pose_frames(4), betas=betas, fps=60.0)
    assert main(["convert", str(npz), str(tmp_path / "a.bvh"), "--body-model", str(model), "--fps", "30"]) == 0
    back = load_bvh(tmp_path / "a.bvh")
    assert back.num_frames == 2 and back.fps == 30.0
    knee = back.skeleton.index("left_knee")
    np.testing.assert_allclose(back.local_positions[0, knee], 110 * (NEUTRAL_JOINTS_M[4] - NEUTRAL_JOINTS_M[1]),
                               atol=1e-5)
    assert main(["convert", str(CLIP_BVH), str(tmp_path / "b.bvh"), "--body-model", str(model)]) == 1
    assert "body model applies to AMASS .npz motions only" in capsys.readouterr().err
