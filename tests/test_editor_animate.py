"""The editor as an animator's tool, in a real Chromium (issue 29): a timeline no click can lose a key on (zoom,
range, multi-key drag, loop, real-time playback), posing on the figure (rotate a joint, foot IK, mirror, copy and
paste) that reaches the downloaded BVH, undo/redo, the work restored after a reload, a confirm before keys are
dropped, onion skin and variants, an upload refused from its size, an uploaded clip restored to a server that lost it,
the jobs export run by the library, and a cancelled job (where the server has the job API).

KINETWEEN_EDITOR_SCREENSHOT=docs/editor.png also writes docs/editor_posing.png, editor_onion.png and
editor_variants.png."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from editor_page import (E, KICK, WALK, click_timeline, drag, httpx, keys, open_clip, screenshot_to,
                         timeline_point, wait_ready, wait_result)

pytestmark = [pytest.mark.browser, pytest.mark.usefixtures("one_thread")]


def joint_index(page, name: str) -> int:
    return page.evaluate(f"{E}.state.clip.skeleton.names").index(name)


def key_values(page, at: int) -> list[float]:
    return page.evaluate(f"{E}.state.keys.find((k) => k.at === {at}).values")


def pick_joint(page, name: str) -> tuple[float, float]:
    """Click joint `name` of the figure (a raycast on the page); returns its page position."""
    x, y = page.evaluate(f"{E}.viewer.screenOf({joint_index(page, name)})")
    page.mouse.click(x, y)
    assert page.inner_text("#joint-label").startswith(name), page.inner_text("#joint-label")
    return x, y


def drag_gizmo(page, at: tuple[float, float], by: tuple[float, float]) -> None:
    """Drag the gizmo from its centre (free rotation, or free move in the view's plane)."""
    drag(page, at, (at[0] + by[0], at[1] + by[1]), steps=8)


def positions(page, values) -> np.ndarray:
    return np.array(page.evaluate("(v) => import('/static/js/bvh.js').then((m) => "
                                  f"m.positionsOf({E}.state.clip.bvh, v))", values))


def test_the_timeline_never_loses_a_key(page):
    open_clip(page, KICK)  # 179 frames on ~900 px: about 5 px a frame
    assert page.evaluate(f"{E}.timeline.pixelsPerFrame()") < 6
    for f in range(10):  # clicking next to a key keys that frame, and removes nothing
        click_timeline(page, f, "keys")
    assert keys(page) == list(range(10))
    click_timeline(page, 40, "keys")
    click_timeline(page, 41, "keys")
    click_timeline(page, 5, "keys", dx=2)  # 2 px beside key 5: selects it
    click_timeline(page, 41, "keys")  # a click on a key selects it
    assert keys(page) == list(range(10)) + [40, 41]
    assert page.evaluate(f"[...{E}.timeline.selected]") == [41]
    page.mouse.move(*timeline_point(page, 40, "keys"))  # hover highlight
    assert page.evaluate(f"{E}.timeline.hover.key.at") == 40

    # Zoom around the pointer, then pan; F shows all again.
    for _ in range(4):
        page.mouse.wheel(0, -100)
    assert page.evaluate(f"{E}.timeline.pixelsPerFrame()") > 10
    view = page.evaluate(f"{E}.timeline.view")
    assert view[0] <= 40 <= view[1]
    page.keyboard.down("Shift")
    page.mouse.wheel(0, 100)
    page.keyboard.up("Shift")
    assert page.evaluate(f"{E}.timeline.view")[0] > view[0]
    page.keyboard.press("f")
    assert page.evaluate(f"{E}.timeline.view") is None

    # Two keys dragged together; a range keyed, deleted, restored by undo, deleted again by redo.
    click_timeline(page, 40, "keys")
    page.keyboard.down("Shift")
    click_timeline(page, 41, "keys")
    page.keyboard.up("Shift")
    drag(page, timeline_point(page, 41, "keys"), timeline_point(page, 51, "keys"))
    assert keys(page) == list(range(10)) + [50, 51]
    drag(page, timeline_point(page, 100, "keys"), timeline_point(page, 110, "keys"))
    assert page.evaluate(f"{E}.timeline.range") == [100, 110]
    page.keyboard.press("k")
    assert keys(page) == list(range(10)) + [50, 51] + list(range(100, 111))
    page.keyboard.press("Delete")
    assert keys(page) == list(range(10)) + [50, 51]
    page.keyboard.press("Control+z")
    assert keys(page)[-11:] == list(range(100, 111))
    page.keyboard.press("Control+Shift+z")
    assert keys(page) == list(range(10)) + [50, 51]
    for _ in range(3):  # the delete, the keyed range, the drag
        page.click("#undo")
    assert keys(page) == list(range(10)) + [40, 41]

    # Playback in real time at the clip's 15 fps, looping over a range.
    page.keyboard.press("Home")
    page.keyboard.press(" ")
    t0 = page.evaluate("performance.now()")
    time.sleep(1.2)
    f, t1 = page.evaluate(f"[{E}.state.frame, performance.now()]")
    page.keyboard.press(" ")
    expected = (t1 - t0) / 1000 * 15
    assert abs(f - expected) <= 4, (f, expected)
    drag(page, timeline_point(page, 20, "keys"), timeline_point(page, 26, "keys"))
    page.keyboard.press("l")
    assert page.evaluate(f"{E}.timeline.loop") == [20, 26]
    page.keyboard.press(" ")
    seen = set()
    for _ in range(12):
        time.sleep(0.15)
        seen.add(page.evaluate(f"{E}.state.frame"))
    page.keyboard.press(" ")
    assert seen <= set(range(20, 27)) and len(seen) >= 3, seen
    assert "· 1.33 s" in page.inner_text("#frame-label") or "s /" in page.inner_text("#frame-label")

    page.keyboard.press("?")  # the help overlay lists the shortcuts
    assert page.is_visible("#help") and "Ctrl+Z" in page.inner_text("#help")
    page.keyboard.press("Escape")
    assert not page.is_visible("#help")
    assert page.problems == []


def test_posing_reaches_the_downloaded_bvh(page, server_url, tmp_path):
    from kinetween.data.bvh import read_bvh_text
    from kinetween.data.kinematics import global_positions

    open_clip(page, WALK, 60)
    clip0 = page.evaluate(f"{E}.state.clip.bvh.frames[0]")
    for f in (0, 40):
        click_timeline(page, f, "keys")
    page.evaluate(f"{E}.setFrame(0)")

    # FK rotate: the forearm, by the gizmo's free rotation.
    at = pick_joint(page, "LowerArm_L")
    drag_gizmo(page, at, (45, 35))
    arm = joint_index(page, "LowerArm_L")
    posed0 = key_values(page, 0)
    channels = page.evaluate(f"{E}.state.clip.bvh.channels[{arm}].filter((c) => c.kind === 'rotation')"
                             ".map((c) => c.index)")
    assert max(abs(posed0[i] - clip0[i]) for i in channels) > 5  # degrees
    assert page.inner_text("#key-list") == "keys at 0✎, 40"
    hand = joint_index(page, "Hand_L")
    moved = np.linalg.norm(positions(page, posed0)[hand] - positions(page, clip0)[hand])
    assert moved > 3, moved  # cm
    screenshot_to(page, "posing", tmp_path)

    # Foot IK at 40: the foot goes where it is dragged, the knee follows, the hips stay.
    page.evaluate(f"{E}.setFrame(40)")
    before40 = key_values(page, 40)
    at = pick_joint(page, "Foot_L")
    page.keyboard.press("g")
    assert page.inner_text("#joint-label") == "Foot_L: move (IK)"
    drag_gizmo(page, at, (0, -40))
    after40 = key_values(page, 40)
    p0, p1 = positions(page, before40), positions(page, after40)
    foot, knee, hips = (joint_index(page, n) for n in ("Foot_L", "LowerLeg_L", "Hips"))
    assert p1[foot][1] - p0[foot][1] > 3 and np.linalg.norm(p1[knee] - p0[knee]) > 1
    assert np.allclose(p1[hips], p0[hips], atol=1e-6)
    bone = [np.linalg.norm(p[foot] - p[knee]) for p in (p0, p1)]
    assert abs(bone[0] - bone[1]) < 1e-3  # a rigid shin

    # Undo restores the pose before the IK drag, redo brings it back.
    page.keyboard.press("Control+z")
    assert np.allclose(key_values(page, 40), before40, atol=1e-6)
    page.keyboard.press("Control+Shift+z")
    assert np.allclose(key_values(page, 40), after40, atol=1e-6)

    # Mirror twice is the pose again; copy the pose at 0 and paste it at 20: a third key.
    page.keyboard.press("Escape")
    page.keyboard.press("m")
    mirrored = positions(page, key_values(page, 40))
    # left and right swapped, reflected about the figure's own middle plane through the hips, which stay (joint 0,
    # the static joint_Root on the ground, is not part of the figure)
    names = page.evaluate(f"{E}.state.clip.skeleton.names")
    swap = [names.index(n[:-1] + {"L": "R", "R": "L"}[n[-1]]) if n[-2:] in ("_L", "_R") else i
            for i, n in enumerate(names)]
    across = p1[names.index("Shoulder_L")] - p1[names.index("Shoulder_R")]
    across[1] = 0
    across /= np.linalg.norm(across)
    rel = p1[swap] - p1[hips]
    reflected = rel - 2 * (rel @ across)[:, None] * across
    assert np.allclose(mirrored[hips], p1[hips]) and np.allclose((mirrored - p1[hips])[1:], reflected[1:], atol=0.05)
    page.keyboard.press("m")
    assert np.allclose(positions(page, key_values(page, 40)), p1, atol=1e-3)
    page.evaluate(f"{E}.setFrame(0)")
    page.keyboard.press("Control+c")
    page.evaluate(f"{E}.setFrame(20)")
    page.keyboard.press("Control+v")
    assert keys(page) == [0, 20, 40] and np.allclose(key_values(page, 20), posed0)

    # Generate: the posed keys go as a BVH of the key poses; the download at 30 fps has them at their frames.
    page.click("#generate")
    wait_result(page, "inbetween")
    request = page.evaluate(f"{E}.state.result.request")
    assert "motion" in request and request["at"] == [0, 20, 40] and "clip" not in request
    with page.expect_download() as dl:
        page.click("#download-bvh")
    motion = read_bvh_text(Path(dl.value.path()).read_text(), "download")
    assert motion.fps == 30 and motion.num_frames == 119
    got = global_positions(motion)
    for at15, values in ((0, posed0), (40, key_values(page, 40))):
        assert np.allclose(got[at15 * 2], positions(page, values), atol=0.05), at15
    assert np.linalg.norm(got[0][hand] - positions(page, clip0)[hand]) > 3
    assert page.problems == []


def test_a_shot_from_the_rest_pose_and_work_restored_after_reload(page):
    open_clip(page, WALK, 45)
    click_timeline(page, 10, "keys")
    page.dismiss = True  # "New shot" drops keys: asked first, and refused keeps them
    page.click("#new-shot")
    assert len(page.dialogs) == 1 and "dropped" in page.dialogs[0] and keys(page) == [10]
    page.dismiss = False
    page.click("#new-shot")
    assert keys(page) == [0]
    rest = key_values(page, 0)
    page.evaluate(f"{E}.setFrame(30)")
    page.keyboard.press("k")  # between keys the pose is held: the rest pose keyed at 30, then its root moved
    at = pick_joint(page, "Hips")
    page.keyboard.press("g")
    assert page.inner_text("#joint-label") == "Hips: move the root"
    drag_gizmo(page, at, (-60, 0))
    hips = joint_index(page, "Hips")
    assert np.linalg.norm(positions(page, key_values(page, 30))[hips] - positions(page, rest)[hips]) > 5
    page.fill("#seed", "7")
    page.dispatch_event("#seed", "change")
    page.fill("#steps", "3")
    page.dispatch_event("#steps", "change")
    page.evaluate("document.activeElement.blur()")
    page.keyboard.press("Control+z")  # settings are undone too
    assert page.input_value("#steps") == "5" and page.input_value("#seed") == "7"
    page.click("#generate")
    info = wait_result(page, "inbetween")
    assert info["keyframes"] == "0,30" and info["frames"] == "45"
    shot = page.evaluate(f"{E}.state.keys")
    text = page.inner_text("#result-info")

    page.reload()
    wait_ready(page)
    assert page.evaluate(f"{E}.state.keys") == shot
    assert page.input_value("#seed") == "7" and page.inner_text("#result-info") == text
    assert page.inner_text("#status").startswith("restored the saved shot: 2 key poses")
    assert page.evaluate(f"{E}.state.useClip") is False

    # Switching clips asks first; accepted, it is one undo step.
    page.select_option("#clip-select", KICK)
    page.wait_for_function(f"{E}.state.clip.id === '{KICK}'")
    assert "dropped" in page.dialogs[-1] and keys(page) == []
    page.keyboard.press("Control+z")
    page.wait_for_function(f"{E}.state.clip.id === '{WALK}'")
    assert page.evaluate(f"{E}.state.keys") == shot
    assert page.problems == []


def test_onion_skin_key_ghost_and_variants(page, tmp_path):
    open_clip(page, WALK, 60)
    for f in (0, 30, 59):
        click_timeline(page, f, "keys")
    page.fill("#samples", "3")
    page.dispatch_event("#samples", "change")
    page.click("#generate")
    assert wait_result(page, "inbetween")["variants"] == "3"
    # K on a generated frame keys the pose on screen (the variant's frame), not the clip's
    page.evaluate(f"{E}.setFrame(12)")
    page.keyboard.press("k")
    generated = page.evaluate("(() => { const r = window.kinetweenEditor.state.result; "
                              "return import('/static/js/result.js').then((m) => m.values(r, 0, 12)); })()")
    clip12 = page.evaluate(f"{E}.state.clip.bvh.frames[12]")
    assert keys(page) == [0, 12, 30, 59] and np.allclose(key_values(page, 12), generated)
    assert not np.allclose(key_values(page, 12), clip12, atol=0.5)
    page.keyboard.press("Control+z")
    assert keys(page) == [0, 30, 59]
    page.evaluate(f"{E}.setFrame(30)")
    assert page.evaluate(f"{E}.viewer.keyGhost.group.visible")  # the key's ghost at its key only
    page.evaluate(f"{E}.setFrame(16)")
    assert not page.evaluate(f"{E}.viewer.keyGhost.group.visible")
    page.check("#onion")
    assert page.evaluate(f"{E}.viewer.onion.filter((o) => o.figure.group.visible).length") == 4
    page.select_option("#layout", "one")
    screenshot_to(page, "onion", tmp_path)
    assert page.evaluate(f"{E}.viewer.entries.length") == 1
    page.uncheck("#onion")
    page.select_option("#layout", "side")
    offsets = page.evaluate(f"{E}.viewer.entries.slice(0, 3).map((e) => e.figure.offset.x)")
    assert offsets[0] == 0 and sorted(offsets) == [offsets[2], 0, offsets[1]] and offsets[1] > 50
    page.evaluate(f"{E}.setFrame(20)")
    screenshot_to(page, "variants", tmp_path)
    page.evaluate("document.activeElement.blur()")
    page.keyboard.press("v")  # the next variant leads
    assert page.evaluate(f"{E}.state.selected") == 1 and page.is_checked("#variants input[value='1']")
    assert page.problems == []


def test_an_upload_over_the_limit_is_refused_before_sending(page, server_url, tmp_path):
    limit = httpx.get(server_url + "api/version").json()["limits"]["upload_bytes"]
    big = tmp_path / "huge.bvh"
    big.write_bytes(b"HIERARCHY\n" + b" " * (limit + 10))
    sent = []
    page.on("request", lambda r: sent.append(r.url) if r.method == "POST" else None)
    page.set_input_files("#file-input", str(big))
    page.wait_for_function("document.getElementById('status').className === 'error'", timeout=10_000)
    assert "nothing was sent" in page.inner_text("#status") and sent == []
    assert page.problems == []


def test_the_exported_jobs_run_in_the_library(page, tmp_path, monkeypatch):
    from kinetween.api import load_model, read_jobs, run_inbetween
    from kinetween.jobs import job_request
    from kinetween.data.kinematics import global_positions

    open_clip(page, WALK, 40)
    for f in (0, 39):
        click_timeline(page, f, "keys")
    page.evaluate(f"{E}.setFrame(39)")
    drag_gizmo(page, pick_joint(page, "UpperArm_R"), (30, 30))
    files, downloads = {}, []
    page.on("download", downloads.append)
    page.click("#export-jobs")
    deadline = time.monotonic() + 10
    while len(downloads) < 2 and time.monotonic() < deadline:
        page.wait_for_timeout(50)
    for dl in downloads:
        dl.save_as(tmp_path / dl.suggested_filename)
        files[dl.suggested_filename] = tmp_path / dl.suggested_filename
    name = "dataset-1_walk_happy_002_shot"
    assert sorted(files) == [f"{name}_jobs.json", f"{name}_keys.bvh"]
    assert f"kinetween inbetween --jobs {name}_jobs.json" in page.inner_text("#status")
    monkeypatch.chdir(tmp_path)
    jobs = read_jobs(f"{name}_jobs.json")
    assert jobs == [{"poses": f"{name}_keys.bvh", "at": [0, 39], "out": f"{name}.bvh", "length": 40, "seed": 0}]
    [result] = run_inbetween(load_model(), [job_request(jobs[0], number=1)])  # what `--jobs` runs, without writing
    motions, at = result.motions, result.keyframes
    got = global_positions(motions[0])
    assert motions[0].num_frames == 40 and at == [0, 39]
    assert np.allclose(got[39], positions(page, key_values(page, 39)), atol=0.05)
    assert json.loads(files[f"{name}_jobs.json"].read_text()) == jobs
    assert page.problems == []


def test_cancel_stops_the_servers_work(page, server_url):
    paths = httpx.get(server_url + "openapi.json").json()["paths"]
    if "/api/jobs" not in paths:
        pytest.skip("this server has no job API (POST /api/jobs)")
    open_clip(page, WALK, 60)
    for f in (0, 59):
        click_timeline(page, f, "keys")
    page.fill("#length", "4000")
    page.dispatch_event("#length", "change")
    page.fill("#samples", "4")
    page.dispatch_event("#samples", "change")
    page.click("#generate")
    page.wait_for_selector("#cancel", state="visible", timeout=10_000)
    # the progress bar and the steps done of the job's total, as the server reports them
    page.wait_for_function("document.getElementById('progress-bar').value > 0", timeout=30_000)
    assert " steps (" in page.inner_text("#status")
    jobs = page.evaluate("performance.getEntriesByType('resource').map((r) => r.name)"
                         ".filter((n) => /\\/api\\/jobs\\/[^/]+$/.test(n))")
    job = jobs[-1].rsplit("/", 1)[1]
    state = httpx.get(server_url + f"api/jobs/{job}").json()
    assert state["status"] == "running" and 0 < state["done"] < state["total"], state
    t0 = time.perf_counter()
    page.click("#cancel")
    while True:  # the server's work stops within a second of the click
        state = httpx.get(server_url + f"api/jobs/{job}").json()
        if state["status"] != "running" or time.perf_counter() - t0 > 5:
            break
        time.sleep(0.02)
    stopped = time.perf_counter() - t0
    assert state["status"] == "cancelled" and stopped < 1.0, (state, stopped)
    assert httpx.get(server_url + "api/health").json()["running"] is False
    page.wait_for_function("document.getElementById('status').className === 'error'", timeout=10_000)
    assert "cancelled" in page.inner_text("#status") and page.is_hidden("#cancel")
    print(f"cancel to stopped: {stopped:.3f} s")

    # Behind another client's job the page shows its place in the queue, then its result.
    other = httpx.post(server_url + "api/jobs", json={"kind": "inbetween", "request": {
        "clip": WALK, "keyframes": [0, 59], "length": 4000, "num_samples": 4, "include_bvh": False}}).json()
    page.fill("#length", "60")
    page.dispatch_event("#length", "change")
    page.fill("#samples", "1")
    page.dispatch_event("#samples", "change")
    page.click("#generate")
    page.wait_for_function("document.getElementById('status-text').textContent.includes('queued, 1 ahead')",
                           timeout=10_000)
    httpx.delete(server_url + f"api/jobs/{other['id']}")
    assert wait_result(page, "inbetween")["frames"] == "60"
    assert page.problems == []


def test_an_uploaded_clip_is_restored_to_a_server_that_lost_it(page, server_url):
    from conftest import FIXTURES

    page.set_input_files("#file-input", str(FIXTURES / "real" / "dataset-1_bow_sad_001.bvh"))
    page.wait_for_function(f"{E}.state.clip && {E}.state.clip.id.startsWith('upload-')", timeout=10_000)
    first = page.evaluate(f"{E}.state.clip.id")
    page.evaluate("document.activeElement.blur()")
    for f in (0, 20):
        click_timeline(page, f, "keys")
    shot = page.evaluate(f"{E}.state.keys")
    assert httpx.delete(server_url + f"api/clips/{first}").status_code == 204  # as a restarted server would
    page.reload()
    wait_ready(page)
    again = page.evaluate(f"{E}.state.clip")
    assert again["id"].startswith("upload-") and again["id"] != first and again["name"] == "dataset-1_bow_sad_001.bvh"
    assert page.evaluate(f"{E}.state.keys") == shot
    assert page.inner_text("#status").startswith("restored the saved shot: 2 key poses on dataset-1_bow_sad_001.bvh")
    assert page.problems == []
