"""The browser editor on the user's own rig, in a real Chromium (issue 27): a Mixamo-named clip with a split spine, a
twist bone and two fingers of two joints on each hand (built from a fixture with tests/test_retarget.py's builders)
is uploaded and drawn whole, posed (a finger by FK, a hand by IK through the mapped arm), generated and downloaded
on its own rig with every key pose exact on every joint and the frames the library's; a rig without legs is refused
with the server's reason and changes nothing; two clips of the rig stitch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import REAL
from editor_page import E, click_timeline, drag, httpx, screenshot_to, wait_result
from kinetween.data.bvh import bvh_text, load_bvh, read_bvh_text
from kinetween.data.kinematics import global_positions
from kinetween.data.motion import Motion
from kinetween.data.retarget import standing_height
from kinetween.data.skeleton import Skeleton
from test_retarget import MIXAMO, add_fingers, add_twist, rename, split_bone

pytestmark = [pytest.mark.browser, pytest.mark.usefixtures("one_thread")]
NAMES = {**MIXAMO, "SpineMid": "mixamorig:Spine1", "Chest": "mixamorig:Spine2",
         "UpperArm_twist_L": "mixamorig:LeftArmTwist"}
FINGER = "mixamorig:LeftHandIndex1"


def mixamo(clip: str, frames: int = 40) -> Motion:
    """A 40-frame (30 fps) fixture on a Mixamo rig: mixamorig: names, Spine / Spine1 / Spine2, a twist bone under
    the left arm, index and thumb (two joints each) on both hands."""
    m = load_bvh(REAL / f"{clip}.bvh").slice(0, frames)
    m = add_twist(split_bone(m, "Chest", "SpineMid"), "UpperArm_L", "UpperArm_twist_L")
    for side, prefix in (("L", "mixamorig:LeftHand"), ("R", "mixamorig:RightHand")):
        m = add_fingers(with_hand_tip(m, f"Hand_{side}"), f"Hand_{side}", prefix)
    return rename(m, NAMES)


def with_hand_tip(m: Motion, hand: str) -> Motion:
    """The hand's End Site 0.4 of the forearm's length along it (the fixtures' hands end where they start), so
    that add_fingers makes fingers of 4 cm bones."""
    sk = m.skeleton
    h = sk.index(hand)
    ends = {**sk.end_sites, h: sk.offsets[h] * 0.4}
    return Motion(Skeleton(sk.names, sk.parents, sk.offsets, sk.channels, ends), m.fps, m.local_rotations,
                  m.local_positions)


def without_legs(m: Motion) -> Motion:
    sk = m.skeleton
    keep = [j for j, n in enumerate(sk.names) if not any(w in n for w in ("Leg", "Foot", "Toe"))]
    new = Skeleton(tuple(sk.names[j] for j in keep),
                   tuple(keep.index(sk.parents[j]) if sk.parents[j] >= 0 else -1 for j in keep), sk.offsets[keep],
                   tuple(sk.channels[j] for j in keep), {keep.index(j): e for j, e in sk.end_sites.items() if j in keep})
    return Motion(new, m.fps, m.local_rotations[:, keep], m.local_positions[:, keep])


def upload(page, path: Path) -> None:
    page.set_input_files("#file-input", str(path))
    page.wait_for_function(f"document.getElementById('status-text').textContent === 'loaded {path.name}'",
                           timeout=30_000)
    page.evaluate("document.activeElement.blur()")


def pick(page, name: str) -> tuple[float, float]:
    """Select joint `name` from the joint list; returns its page position (where the gizmo is)."""
    page.select_option("#joint-select", label=name)
    assert page.inner_text("#joint-label").startswith(name), page.inner_text("#joint-label")
    return tuple(page.evaluate(f"{E}.viewer.screenOf({E}.state.clip.skeleton.names.indexOf('{name}'))"))


def key_values(page, at: int) -> list[float]:
    return page.evaluate(f"{E}.state.keys.find((k) => k.at === {at}).values")


def fk(page, values) -> np.ndarray:
    return np.array(page.evaluate("(v) => import('/static/js/bvh.js').then((m) => "
                                  f"m.positionsOf({E}.state.clip.bvh, v))", values))


def test_the_editor_on_a_mixamo_rig_with_fingers(page, server_url, tmp_path, model):
    from kinetween.api import inbetween_poses, resample
    from kinetween.config import SampleConfig
    from kinetween.server.clips import rig_error

    # A rig without legs: the server's one-line reason, and nothing changes (the upload is not kept).
    legless = without_legs(load_bvh(REAL / "dataset-1_walk_happy_002.bvh").slice(0, 20))
    (tmp_path / "no_legs.bvh").write_text(bvh_text(legless))
    before = (page.evaluate(f"{E}.state.clip.id"), httpx.get(server_url + "api/clips").json()["clips"])
    page.set_input_files("#file-input", str(tmp_path / "no_legs.bvh"))
    page.wait_for_function("document.getElementById('status').className === 'error'", timeout=30_000)
    reason = rig_error(read_bvh_text(bvh_text(legless), "no_legs.bvh"))
    assert reason and page.inner_text("#status") == ("no_legs.bvh: not the model's skeleton, and it does not map "
                                                     f"onto the model's body: {reason}")
    assert (page.evaluate(f"{E}.state.clip.id"), httpx.get(server_url + "api/clips").json()["clips"]) == before

    # The Mixamo rig, drawn whole: every joint below the static mixamorig:Reference, sides from the mapping.
    walk = mixamo("dataset-1_walk_happy_002")
    path = tmp_path / "mixamo_walk.bvh"
    path.write_text(bvh_text(walk))
    rig = read_bvh_text(path.read_text(), "rig")  # in the file's joint order
    upload(page, path)
    names = page.evaluate(f"{E}.state.clip.skeleton.names")
    assert names == list(rig.skeleton.names) and len(names) == 32
    figure = f"{E}.viewer.entries[0].figure"
    drawn = page.evaluate(f"{figure}.joints.map((j) => {figure}.names[j])")
    assert drawn == names[1:]  # fingers, twist and the extra spine joint included
    sides = dict(zip(names, page.evaluate(f"{figure}.sides")))
    assert all(sides[n] == ("left" if "Left" in n else "right" if "Right" in n else "centre") for n in drawn)
    radii = dict(zip(names, page.evaluate(f"{figure}.radii")))
    assert radii[FINGER] < 0.5 * radii["mixamorig:LeftForeArm"]  # small joints drawn small
    assert page.locator("#joint-select option").count() == 1 + 31
    assert page.inner_text("#clip-info").endswith(
        "its own rig of 32 joints, mapped onto the model's body; 8 outside it (mixamorig:LeftHandIndex1, "
        "mixamorig:LeftHandIndex2, mixamorig:LeftHandThumb1, mixamorig:LeftHandThumb2, …) are interpolated between "
        "the key poses")

    # Key frames on the timeline (40 frames at 30 fps = 20 at the model's 15).
    page.fill("#length", "20")
    page.dispatch_event("#length", "change")
    for f in (0, 10, 19):
        click_timeline(page, f, "keys")
    assert page.evaluate(f"{E}.state.keys.map((k) => k.at)") == [0, 10, 19]

    # FK: a finger turned at 10 by the gizmo's free rotation; nothing else moves but the finger's tip.
    page.evaluate(f"{E}.setFrame(10)")
    clip10 = key_values(page, 10)
    at = pick(page, FINGER)
    drag(page, at, (at[0] + 45, at[1] + 35), steps=8)
    posed10 = key_values(page, 10)
    j = names.index(FINGER)
    channels = page.evaluate(f"{E}.state.clip.bvh.channels[{j}].filter((c) => c.kind === 'rotation')"
                             ".map((c) => c.index)")
    assert max(abs(posed10[i] - clip10[i]) for i in channels) > 5  # degrees
    moved = np.linalg.norm(fk(page, posed10) - fk(page, clip10), axis=-1)
    assert moved[names.index("mixamorig:LeftHandIndex2")] > 0.3 and moved[[k for k, n in enumerate(names)
                                                                           if "Index" not in n]].max() < 1e-6
    screenshot_to(page, "rig", tmp_path)
    page.keyboard.press("g")  # a finger does not move: the note says what does
    assert page.inner_text("#status") == (f"{FINGER}: move works on the root and, by IK, on mixamorig:LeftHand, "
                                          "mixamorig:RightHand, mixamorig:LeftFoot, mixamorig:RightFoot; other "
                                          "joints rotate (R)")

    # IK: the left hand at 19 dragged up; the elbow follows through the mapped forearm, the shoulder stays.
    page.evaluate(f"{E}.setFrame(19)")
    before19 = key_values(page, 19)
    at = pick(page, "mixamorig:LeftHand")
    page.keyboard.press("g")
    assert page.inner_text("#joint-label") == "mixamorig:LeftHand: move (IK)"
    drag(page, at, (at[0], at[1] - 40), steps=8)
    p0, p1 = fk(page, before19), fk(page, key_values(page, 19))
    hand, elbow, arm = (names.index(f"mixamorig:Left{n}") for n in ("Hand", "ForeArm", "Arm"))
    assert np.linalg.norm(p1[hand] - p0[hand]) > 3 and np.linalg.norm(p1[elbow] - p0[elbow]) > 1
    assert np.allclose(p1[arm], p0[arm], atol=1e-6)
    assert abs(np.linalg.norm(p1[hand] - p1[elbow]) - np.linalg.norm(p0[hand] - p0[elbow])) < 1e-3
    assert page.inner_text("#key-list") == "keys at 0, 10✎, 19✎"

    # Mirror swaps left and right by the mapping (fingers by their names): twice is the pose again.
    page.keyboard.press("Escape")
    page.keyboard.press("m")
    mirrored = fk(page, key_values(page, 19))
    twist = names.index(NAMES["UpperArm_twist_L"])  # the left arm's only: it follows the arm, has no mirror image
    swap = [names.index(n.replace("Left", "#").replace("Right", "Left").replace("#", "Right")) if i != twist
            else i for i, n in enumerate(names)]
    hips = names.index("mixamorig:Hips")
    across = p1[names.index("mixamorig:LeftShoulder")] - p1[names.index("mixamorig:RightShoulder")]
    across[1] = 0
    across /= np.linalg.norm(across)
    rel = p1[swap] - p1[hips]
    reflected = rel - 2 * (rel @ across)[:, None] * across
    err = np.linalg.norm((mirrored - p1[hips]) - reflected, axis=-1)
    assert err[[k for k in range(1, len(names)) if k != twist]].max() < 0.05, dict(zip(names, err.round(3)))
    page.keyboard.press("m")
    assert np.allclose(fk(page, key_values(page, 19)), p1, atol=1e-3)

    # The standing pose on this rig (a new shot starts from it): up, arms down, fingers on down, left toward +X.
    rest = np.array(page.evaluate("import('/static/js/bvh.js').then((m) => { const b = "
                                  f"{E}.state.clip.bvh; return m.positionsOf(b, m.standingPose(b, b.frames[0])); }})"))
    at = {n: rest[names.index(f"mixamorig:{n}")] for n in ("Head", "Hips", "LeftArm", "LeftHand", "LeftHandIndex2",
                                                           "RightHand", "LeftToeBase")}
    assert at["Head"][1] > at["Hips"][1] > at["LeftHand"][1] > at["LeftHandIndex2"][1]
    assert at["LeftArm"][1] - at["LeftHand"][1] > 30 and at["LeftHand"][0] - at["RightHand"][0] > 20
    # on the clip's ground (the static mixamorig:Reference there counts among the lowest joints, as joint_Root does)
    assert abs(rest[1:, 1].min() - fk(page, page.evaluate(f"{E}.state.clip.bvh.frames[0]"))[1:, 1].min()) < 2

    # Generate and play; the download is on the rig at its own 30 fps, every key pose exact on every joint, and
    # its frames the library's answer to the same request.
    page.click("#generate")
    wait_result(page, "inbetween")
    assert page.evaluate(f"{E}.viewer.entries[0].figure.joints.length") == 31
    page.click("#play")
    page.wait_for_function(f"{E}.state.frame > 3", timeout=10_000)
    page.click("#play")
    request = page.evaluate(f"{E}.state.result.request")
    assert request["at"] == [0, 10, 19] and "motion" in request
    with page.expect_download() as dl:
        page.click("#download-bvh")
    got = read_bvh_text(Path(dl.value.path()).read_text(), "download")
    sk, want = got.skeleton, rig.skeleton
    assert (sk.names, sk.parents, sk.channels, got.fps, got.num_frames) == \
        (want.names, want.parents, want.channels, 30.0, 39)
    assert np.allclose(sk.offsets, want.offsets)
    keys = read_bvh_text(request["motion"], "keys")
    height = standing_height(want)
    err = np.abs(global_positions(got)[[0, 20, 38]] - global_positions(keys)).max()
    assert err / height <= 1e-4, err
    config = SampleConfig.from_options(sampler=request["sampler"], num_inference_steps=request["num_inference_steps"],
                                       noise_scale=request["noise_scale"])
    library = resample(inbetween_poses(model, keys, request["at"], length=20, seed=request["seed"], config=config)[0],
                       30, "fps")
    assert np.abs(global_positions(got) - global_positions(library)).max() < 0.05  # cm

    # Stitch: a second clip of the rig (opened from its file), then the first after it.
    first = page.evaluate(f"{E}.state.clip.id")
    run = mixamo("dataset-2_run_active_001")
    (tmp_path / "mixamo_run.bvh").write_text(bvh_text(run))
    upload(page, tmp_path / "mixamo_run.bvh")
    assert page.dialogs and page.evaluate(f"{E}.state.keys.length") == 0
    page.select_option("#stitch-select", first)
    page.fill("#transition", "10")
    page.click("#stitch")
    wait_result(page, "stitch")
    with page.expect_download() as dl:
        page.click("#download-bvh")
    stitched = read_bvh_text(Path(dl.value.path()).read_text(), "stitched")
    assert stitched.skeleton.names == want.names and stitched.num_frames == 40 + 10 + 40
    run_rig = read_bvh_text(bvh_text(run), "run")
    err = np.abs(global_positions(stitched)[:40] - global_positions(run_rig)).max()
    assert err / height <= 1e-4, err
    assert page.problems == []


def test_a_z_up_rig_in_metres_stands_up_and_poses(page, server_url, tmp_path, model):
    """The same rig Z-up and in metres: drawn standing (the view turns the file's up onto the screen's), a foot
    dragged up by IK rises along the file's Z, the standing pose stands along Z, and the in-between of clip keys
    downloads on the rig as the library makes it."""
    from kinetween.api import inbetween_clip, inbetween_poses, resample
    from kinetween.config import SampleConfig
    from test_retarget import metres, z_up

    rig = z_up(metres(mixamo("dataset-1_walk_happy_002")))
    path = tmp_path / "zup_walk.bvh"
    path.write_text(bvh_text(rig))
    rig = read_bvh_text(path.read_text(), "rig")
    upload(page, path)
    names = page.evaluate(f"{E}.state.clip.skeleton.names")
    assert page.evaluate(f"{E}.state.clip.bvh.up") == [0, 0, 1]
    screen = {n: page.evaluate(f"{E}.viewer.screenOf({names.index('mixamorig:' + n)})")
              for n in ("Head", "Hips", "LeftToeBase")}
    assert screen["Head"][1] < screen["Hips"][1] - 60 and screen["Hips"][1] < screen["LeftToeBase"][1] - 60  # px

    page.fill("#length", "20")
    page.dispatch_event("#length", "change")
    for f in (0, 19):
        click_timeline(page, f, "keys")
    page.evaluate(f"{E}.setFrame(0)")
    foot, knee, hips = (names.index(f"mixamorig:{n}") for n in ("LeftFoot", "LeftLeg", "Hips"))
    before = key_values(page, 0)
    at = pick(page, "mixamorig:LeftFoot")
    page.keyboard.press("g")
    drag(page, at, (at[0], at[1] - 40), steps=8)
    p0, p1 = fk(page, before), fk(page, key_values(page, 0))
    assert p1[foot][2] - p0[foot][2] > 0.03 and np.linalg.norm(p1[knee] - p0[knee]) > 0.01  # metres, along Z
    assert np.allclose(p1[hips], p0[hips], atol=1e-8)
    page.keyboard.press("Control+z")  # back to the clip's pose: the keys go to the server by clip frame
    assert np.allclose(key_values(page, 0), before, atol=1e-9)
    rest = np.array(page.evaluate("import('/static/js/bvh.js').then((m) => { const b = "
                                  f"{E}.state.clip.bvh; return m.positionsOf(b, m.standingPose(b, b.frames[0])); }})"))
    z = {n: rest[names.index(f"mixamorig:{n}")][2] for n in ("Head", "Hips", "LeftHand", "LeftToeBase")}
    assert z["Head"] > z["Hips"] > z["LeftHand"] > z["LeftToeBase"] and z["Head"] - z["LeftToeBase"] > 1.2

    page.click("#generate")
    wait_result(page, "inbetween")
    request = page.evaluate(f"{E}.state.result.request")
    assert request["pose_frames"] == [0, 19] and request["at"] == [0, 19]
    with page.expect_download() as dl:
        page.click("#download-bvh")
    got = read_bvh_text(Path(dl.value.path()).read_text(), "download")
    assert got.skeleton.names == rig.skeleton.names and (got.fps, got.num_frames) == (30.0, 39)
    config = SampleConfig.from_options(sampler=request["sampler"], num_inference_steps=request["num_inference_steps"],
                                       noise_scale=request["noise_scale"])
    # the server takes pose_frames + at as the poses of the clip at 15 fps at those frames, placed at `at`, with the
    # rig calibrated from the whole clip: what inbetween_clip gives for those key frames
    at15 = resample(rig, 15.0, "fps")
    poses = Motion(rig.skeleton, 15.0, at15.local_rotations[[0, 19]], at15.local_positions[[0, 19]])
    library = resample(inbetween_poses(model, poses, [0, 19], length=20, seed=request["seed"], config=config,
                                       rig_from=rig, floor_from=at15)[0], 30, "fps")
    [clip_way] = inbetween_clip(model, rig, [0, 19], length=20, seed=request["seed"], config=config)
    assert np.abs(global_positions(resample(clip_way, 30, "fps")) - global_positions(library)).max() < 1e-9
    assert np.abs(global_positions(got) - global_positions(library)).max() < 0.0005  # metres: 0.05 cm
    source = global_positions(rig)  # 30 fps: the keys at 0 and 19 (15 fps) are its frames 0 and 38
    assert np.abs(global_positions(got)[[0, 38]] - source[[0, 38]]).max() / standing_height(rig.skeleton) <= 1e-4
    assert page.problems == []
