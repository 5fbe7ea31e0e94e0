"""The training skeleton in disguise must reach the model as the training data does: its own rotations, joint by
joint (data/mean_pose_fit.py, limb_calibration.py), and never the body path when its bone axes or units differ
(rig_mapping.is_body_skeleton). What the model sees is what it was trained on, or it in-betweens worse than
interpolation."""

from __future__ import annotations

import numpy as np
import pytest

import kinetween.api as api
from kinetween.data.bvh import load_bvh
from kinetween.data.kinematics import global_positions
from kinetween.data.retarget import detect_mapping, is_body_skeleton, rig_to_body, standing_height
from test_retarget import FIXTURES, MIXAMO, _angle_deg, bones_along_y, metres, rename, z_up

CLIPS = ("dataset-1_walk_happy_002.bvh", "dataset-2_run_active_001.bvh")
RIGS = {"renamed": lambda m: rename(m, MIXAMO), "bones along Y": bones_along_y,
        "renamed, metres, Z-up": lambda m: rename(z_up(metres(m)), MIXAMO)}


@pytest.mark.parametrize("clip", CLIPS)
@pytest.mark.parametrize("rig", list(RIGS))
def test_the_training_skeleton_in_disguise_keeps_its_rotations(clip, rig):
    """Collars, upper arms, thighs, shins and feet come back within 5 degrees of the source's local rotations and
    the toes within 15 (they were 180 degrees off at the right collar and upper arm, from the rest pose's half
    turn about the bone, and 158 at the right foot of the run). The head and hands keep what the rest pose gives
    (about 12 degrees here): the motion does not say more."""
    src = load_bvh(FIXTURES / clip)
    disguised = RIGS[rig](src)
    body, _ = rig_to_body(disguised, detect_mapping(disguised.skeleton))
    names = src.skeleton.names
    limits = {n: 5.0 for n in names if n.startswith(("Shoulder", "UpperArm", "UpperLeg", "LowerLeg", "Foot"))}
    limits.update({"Toes_L": 15.0, "Toes_R": 15.0, "Spine": 3.0, "Chest": 3.0, "Neck": 3.0})
    for name, limit in limits.items():
        j = names.index(name)
        err = _angle_deg(body.local_rotations[:, j], src.local_rotations[:, j]).mean()
        assert err < limit, f"{rig}, {clip}: {name} {err:.1f} degrees from the source's rotation"


def test_only_the_training_skeleton_itself_takes_the_body_path(model):
    walk = load_bvh(FIXTURES / "dataset-1_walk_happy_002.bvh")
    assert is_body_skeleton(walk.skeleton, model.skeleton)
    for built in (bones_along_y, metres, z_up):
        assert not is_body_skeleton(built(walk).skeleton, model.skeleton), built.__name__


@pytest.mark.parametrize("built", [metres, bones_along_y])
def test_the_training_skeleton_in_metres_or_other_axes_in_betweens_as_itself(model, built):
    """The walk fixture with the training skeleton's names, in metres (or with its bones along Y), in-betweened
    through the public path: the same motion as on the skeleton itself, to a few millimetres per metre of height.
    In metres it used to go in as the body, its root 100 times too close: 8 m of error."""
    walk = load_bvh(FIXTURES / "dataset-1_walk_happy_002.bvh")
    rig = built(walk)
    keys = list(range(10)) + [25]
    [own] = api.inbetween_clip(model, walk, keys, method="interpolation")
    [out] = api.inbetween_clip(model, rig, keys, method="interpolation")
    scale = standing_height(rig.skeleton) / standing_height(walk.skeleton)
    gap = np.linalg.norm(global_positions(out) / scale - global_positions(own), axis=-1)[10:25]
    assert gap.max() / standing_height(walk.skeleton) < 0.01
    [gen] = api.inbetween_clip(model, rig, keys, seed=0)
    truth = rig.resample(model.fps).slice(0, 26)
    err = np.linalg.norm(global_positions(gen) - global_positions(truth), axis=-1)[10:25].mean()
    assert err / standing_height(rig.skeleton) < 0.05  # 8.8 cm at 1.75 m; it was 845 cm in metres


def test_the_mean_pose_fit_on_the_calibrations_rotations_is_its_own_fit():
    """The plan hands the limb calibration's forward kinematics on to the mean-pose fit (one pass over the frames,
    not two): the fit must give the same M, bit for bit, as with its own forward kinematics of the same frames.
    A rig with extra spine joints (the collars' ancestor found through them) and bones along Y."""
    from kinetween.data.kinematics import forward_kinematics
    from kinetween.data.mean_pose_fit import MEAN_FIT_JOINTS, fit_to_mean_pose, mean_fit_rig_joints
    from kinetween.data.retarget_plan import default_body, make_plan

    rig = rename(bones_along_y(load_bvh(FIXTURES / "dataset-2_run_active_001.bvh")), MIXAMO)
    mapping = detect_mapping(rig.skeleton)
    plan, body = make_plan(rig, mapping), default_body()
    names, parents = body.skeleton.names, body.skeleton.parents
    joints = MEAN_FIT_JOINTS + ("Foot_L", "Foot_R")
    need = mean_fit_rig_joints(plan.drivers, names, parents, joints)
    assert need and all(j >= 0 for j in need)
    G, _ = forward_kinematics(rig.local_rotations, rig.local_positions, rig.skeleton.parents, joints=need)
    fits = []
    for given in (None, G):
        M = np.array(plan.M, copy=True)
        fit_to_mean_pose(M, rig.skeleton, rig, plan.drivers, names, parents, body.local_positions,
                         body.reference_rotations, joints, G=given)
        fits.append(M)
    assert np.array_equal(fits[0], fits[1])
    assert not np.allclose(fits[0], plan.M)  # the fit turned something: the comparison is not of two no-ops


def _ball_jointed_elbows(m, degrees: float = 25.0):
    """The motion with each upper arm twisted about its bone by a turn that changes frame by frame and each forearm
    turned back (the same joint positions and hands, bit for bit up to rounding), as a rig with ball-jointed elbows
    animated by real capture has them: the forearm leaves the body's hinge plane."""
    from kinetween.data.rotations import quat_to_rotmat, rotmat_to_quat

    names, rot = m.skeleton.names, np.array(m.local_rotations, copy=True)
    t = np.arange(m.num_frames)
    for side, phase in (("L", 0.0), ("R", 1.3)):
        u, lo = names.index(f"UpperArm_{side}"), names.index(f"LowerArm_{side}")
        a = m.local_positions[0, lo] / np.linalg.norm(m.local_positions[0, lo])
        k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        ang = np.radians(degrees) * np.sin(t / 9.0 + phase)
        turn = np.eye(3) + np.sin(ang)[:, None, None] * k + (1 - np.cos(ang))[:, None, None] * (k @ k)
        rot[:, u] = rotmat_to_quat(quat_to_rotmat(rot[:, u]) @ turn)
        rot[:, lo] = rotmat_to_quat(np.swapaxes(turn, -1, -2) @ quat_to_rotmat(rot[:, lo]))
    return type(m)(m.skeleton, m.fps, rot, m.local_positions)


def test_ball_jointed_elbows_come_back_hinged():
    """The walk fixture under Mixamo names with ball-jointed elbows (twisted +-25 degrees frame by frame, the
    positions unchanged) goes onto the body as the same rig with the source's hinged elbows does: where an elbow
    bends by more than 20 degrees, the upper arm's and forearm's rotations within 0.5 degrees of that (without the
    per-frame hinge, ``limb_calibration.hinge_elbows``, they were up to 25 off, and on the ReActIdle rig the
    forearm's features 8-11 std outside the training data's). The joint positions stay the source's."""
    from kinetween.data.reference_pose import bent_frames

    src = load_bvh(FIXTURES / "dataset-1_walk_happy_002.bvh")
    hinged, ball = rename(src, MIXAMO), rename(_ball_jointed_elbows(src), MIXAMO)
    assert np.allclose(global_positions(ball), global_positions(src), atol=1e-6)
    on_body = {}
    for name, rig in (("hinged", hinged), ("ball", ball)):
        on_body[name], _ = rig_to_body(rig, detect_mapping(rig.skeleton))
    names, P = src.skeleton.names, global_positions(src)
    assert np.abs(global_positions(on_body["ball"])[:, 1:] - P[:, 1:]).max() < 0.1  # cm, all but the ground root
    for side in "LR":
        u, lo, h = (names.index(f"{j}_{side}") for j in ("UpperArm", "LowerArm", "Hand"))
        bent = bent_frames(P[:, u], P[:, lo], P[:, h])
        assert bent.sum() > 20
        for j in (u, lo):
            err = _angle_deg(on_body["ball"].local_rotations[bent, j], on_body["hinged"].local_rotations[bent, j])
            twisted = _angle_deg(ball.local_rotations[bent, j], hinged.local_rotations[bent, j])
            assert twisted.max() > 15  # the rig's own rotations are far off: the test can fail
            assert err.max() < 0.5, f"{names[j]}: {err.max():.1f} degrees from the hinged rig's"


def test_cross_of_stacks_is_numpys_bit_for_bit():
    from kinetween.data.reference_pose import cross

    rng = np.random.default_rng(0)
    for sa, sb in (((3,), (3,)), ((11, 3), (3,)), ((3,), (4, 3)), ((5, 7, 3), (5, 7, 3)), ((6, 1, 3), (1, 4, 3))):
        a, b = rng.normal(size=sa), rng.normal(size=sb)
        assert np.array_equal(cross(a, b), np.cross(a, b)), (sa, sb)
    assert np.array_equal(cross(np.ones(3, np.float32), np.arange(3.0)), np.cross(np.ones(3), np.arange(3.0)))
