"""The browser editor in a real Chromium (Debian's, driven by Playwright; skipped where either is missing): load a
shipped clip, mark and retime key frames on the timeline with the mouse, generate, check what the page shows
against the API, download BVH and glTF, variants, interpolation, stitching, an error, no console errors.

Set KINETWEEN_EDITOR_SCREENSHOT=docs/editor.png to also write the README's screenshot there."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import FIXTURES
from editor_page import RUN, WALK, click_timeline, httpx, open_clip, timeline_point, wait_result
from editor_page import keys as key_frames
from kinetween.sampling.inbetween import SampleConfig

pytestmark = [pytest.mark.browser, pytest.mark.usefixtures("one_thread")]


def test_editor_workflow(page, server_url, tmp_path):
    open_clip(page, WALK, 60)
    assert "135 frames at 30 fps (4.50 s) = 68 frames at the model's 15 fps" in page.inner_text("#clip-info")

    for f in (0, 1, 2, 40):  # click the key lane: mark
        click_timeline(page, f, "keys")
    click_timeline(page, 10, "keys")
    click_timeline(page, 10, "keys")  # a second click selects the key: it stays
    assert key_frames(page) == [0, 1, 2, 10, 40]
    page.keyboard.press("Delete")  # only Delete removes the selected key
    assert key_frames(page) == [0, 1, 2, 40]
    click_timeline(page, 30, "scrub")  # scrub to 30, then the button keys the current frame
    assert page.inner_text("#frame-label").startswith("frame 30")
    page.click("#toggle-key")
    page.mouse.move(*timeline_point(page, 40, "keys"))  # drag the key at 40 to 50: its pose is retimed
    page.mouse.down()
    page.mouse.move(*timeline_point(page, 45, "keys"), steps=3)
    page.mouse.move(*timeline_point(page, 50, "keys"), steps=3)
    page.mouse.up()
    keys = page.evaluate("window.kinetweenEditor.state.keys")
    assert [{"src": k["src"], "at": k["at"]} for k in keys] == [
        {"src": 0, "at": 0}, {"src": 1, "at": 1}, {"src": 2, "at": 2}, {"src": 30, "at": 30}, {"src": 40, "at": 50}]
    assert all(k["groups"] is None for k in keys)  # whole poses unless joint groups are chosen
    assert page.inner_text("#key-list") == "keys at 0, 1, 2, 30, 50←40"

    t0 = time.perf_counter()
    page.click("#generate")
    info = wait_result(page, "inbetween")
    seconds = time.perf_counter() - t0
    request = {"clip": WALK, "pose_frames": [0, 1, 2, 30, 40], "at": [0, 1, 2, 30, 50], "length": 60, "seed": 0,
               "num_samples": 1}
    api_times = []
    for _ in range(3):
        t1 = time.perf_counter()
        assert httpx.post(server_url + "api/inbetween", json=request, timeout=180).status_code == 200
        api_times.append(time.perf_counter() - t1)
    api_seconds = sorted(api_times)[1]
    print(f"click to in-between on the page: {seconds:.3f} s; the same request to the API: {api_seconds:.3f} s")
    # About 1 s on an idle machine; on the loaded 2-core test machine 1.6 s (SwiftShader draws every frame on the
    # CPU), so the bound is 3 s, or 6x the same request's own round trip to the API measured here and now where a
    # loaded machine slows the server too (the page parses and draws what the API sends: 3.3x at load 12).
    assert seconds < max(3.0, 6 * api_seconds), f"the in-between took {seconds:.2f} s to appear " \
                                                 f"(the API answered in {api_seconds:.2f} s)"
    assert (info["frames"], info["keyframes"], info["variants"]) == ("60", "0,1,2,30,50", "1")
    text = page.inner_text("#result-info")
    assert text.startswith("1 variant of 60 frames at 15 fps (4.00 s), key poses at 0, 1, 2, 30, 50")

    # Key poses are where they were placed: the result's joints at 0, 1, 2, 30, 50 are the clip's at 0, 1, 2, 30, 40.
    result = np.array(page.evaluate("window.kinetweenEditor.state.result.motions[0].positions"))
    clip = np.array(page.evaluate("window.kinetweenEditor.state.clip.positions"))
    assert result.shape == (60, 22, 3)
    assert np.allclose(result[[0, 1, 2, 30, 50]], clip[[0, 1, 2, 30, 40]], atol=2e-3)
    page.evaluate("window.kinetweenEditor.setFrame(50)")
    assert page.inner_text("#frame-label") == "frame 50 / 59 · 3.33 s / 3.93 s (key pose)"

    # The downloaded BVH is the API's answer to the same request, at the clip's own 30 fps (or at 15 fps).
    request = {"clip": WALK, "pose_frames": [0, 1, 2, 30, 40], "at": [0, 1, 2, 30, 50], "length": 60, "seed": 0,
               "sampler": "ddim", "num_inference_steps": 5, "num_samples": 1}
    api = httpx.post(server_url + "api/inbetween", json={**request, "fps": 30}, timeout=30).json()
    assert page.input_value("#download-fps") == "30"
    with page.expect_download() as dl:
        page.click("#download-bvh")
    assert dl.value.suggested_filename == "dataset-1_walk_happy_002_inbetween_seed0_0.bvh"
    text30 = Path(dl.value.path()).read_text()
    assert text30 == api["motions"][0]["bvh"] and "Frame Time: 0.0333333" in text30
    api15 = httpx.post(server_url + "api/inbetween", json=request, timeout=30).json()
    page.select_option("#download-fps", "15")
    with page.expect_download() as dl:
        page.click("#download-bvh")
    assert Path(dl.value.path()).read_text() == api15["motions"][0]["bvh"]
    with page.expect_download() as dl:
        page.click("#download-glb")
    assert Path(dl.value.path()).read_bytes()[:4] == b"glTF"

    # Another variant: a new seed, another motion through the same key poses.
    page.click("#variant")
    info = wait_result(page, "inbetween", text)
    assert page.input_value("#seed") == "1"
    other = np.array(page.evaluate("window.kinetweenEditor.state.result.motions[0].positions"))
    assert not np.allclose(other, result) and np.allclose(other[[0, 30, 50]], result[[0, 30, 50]], atol=2e-3)

    # Less variety (the sampling temperature) reaches the request: the same seed, another motion, keys kept.
    assert page.input_value("#noise-scale") == str(SampleConfig().noise_scale).rstrip("0").rstrip(".")
    page.fill("#noise-scale", "0.2")
    page.click("#generate")
    page.wait_for_function("window.kinetweenEditor.state.result.noiseScale === 0.2", timeout=30_000)
    assert page.get_attribute("#status", "class") != "error", page.inner_text("#status")
    cooler = np.array(page.evaluate("window.kinetweenEditor.state.result.motions[0].positions"))
    assert not np.allclose(cooler, other) and np.allclose(cooler[[0, 30, 50]], other[[0, 30, 50]], atol=2e-3)
    page.fill("#noise-scale", str(SampleConfig().noise_scale))

    # Planted feet (on, as the library's default) reach the request: off, the same seed moves the legs only.
    assert page.is_checked("#plant-feet") and SampleConfig().plant_feet
    page.fill("#noise-scale", "0.2")
    page.uncheck("#plant-feet")
    page.evaluate("window.previousResult = window.kinetweenEditor.state.result")
    page.click("#generate")
    page.wait_for_function("window.kinetweenEditor.state.result !== window.previousResult", timeout=30_000)
    assert page.get_attribute("#status", "class") != "error", page.inner_text("#status")
    unplanted = np.array(page.evaluate("window.kinetweenEditor.state.result.motions[0].positions"))
    moved = np.abs(unplanted - cooler).max(axis=(0, 2)) > 1e-6  # per joint
    names = page.evaluate("window.kinetweenEditor.state.result.skeleton.names")
    assert moved.any() and all(any(s in names[j] for s in ("Leg", "Foot", "Toe")) for j in np.flatnonzero(moved))
    page.check("#plant-feet")
    page.fill("#noise-scale", str(SampleConfig().noise_scale))

    # Smooth keys (on, as the library's default) reach the request: off and on, the same seed, two motions
    # through the same key poses.
    assert page.is_checked("#smooth-keys") and SampleConfig().smooth_keys
    runs = []
    for smooth in (False, True):
        page.set_checked("#smooth-keys", smooth)
        page.evaluate("window.previousResult = window.kinetweenEditor.state.result")
        page.click("#generate")
        page.wait_for_function("window.kinetweenEditor.state.result !== window.previousResult", timeout=30_000)
        assert page.get_attribute("#status", "class") != "error", page.inner_text("#status")
        runs.append(np.array(page.evaluate("window.kinetweenEditor.state.result.motions[0].positions")))
    assert not np.allclose(runs[0], runs[1]) and np.allclose(runs[0][[0, 30, 50]], runs[1][[0, 30, 50]], atol=2e-3)

    # Three variants overlaid, with the interpolation for comparison; the screenshot of the README.
    page.fill("#samples", "3")
    page.check("#interp")
    text = page.inner_text("#result-info")
    page.click("#generate")
    info = wait_result(page, "inbetween", text)
    assert info["variants"] == "3" and page.locator("#variants input").count() == 3
    assert page.evaluate("window.kinetweenEditor.state.result.interpolation.length") == 60
    page.evaluate("window.kinetweenEditor.setFrame(16)")
    shot = tmp_path / "editor.png"
    page.screenshot(path=str(shot))
    _check_screenshot(shot)
    if os.environ.get("KINETWEEN_EDITOR_SCREENSHOT"):
        shutil.copyfile(shot, os.environ["KINETWEEN_EDITOR_SCREENSHOT"])

    # Stitch the walk and the run with a 20-frame transition.
    page.select_option("#stitch-select", RUN)
    page.fill("#transition", "20")
    text = page.inner_text("#result-info")
    page.click("#stitch")
    info = wait_result(page, "stitch", text)
    assert info["frames"] == str(135 + 20 + 68)
    assert "transition 135-154" in page.inner_text("#result-info")
    assert page.problems == []


def timeline_pixel(page, frame: int) -> list[int]:
    """The RGB of the timeline's canvas inside the key diamond on ``frame``, 3 px right of its centre (clear of the
    playhead and of a hollow key's outline)."""
    return page.evaluate(f"""(() => {{
        const c = document.getElementById('timeline'), tl = window.kinetweenEditor.timeline;
        const dpr = window.devicePixelRatio || 1, x = (tl.x({frame}) + 3) * dpr, y = c.clientHeight / 4 * dpr;
        const d = c.getContext('2d').getImageData(Math.round(x), Math.round(y), 1, 1).data;
        return [d[0], d[1], d[2]]; }})()""")


def test_constraints_partial_key_path_and_fixed_feet(page, server_url):
    """A key on the legs only, the walk's own root path and fixed feet: shown on the page (hollow key, path on the
    ground and on the timeline), and the downloaded BVH is the API's answer to the same request; a request with
    no whole key shows the server's message."""
    open_clip(page, WALK, 60)
    for f in (0, 1, 2, 40):
        click_timeline(page, f, "keys")
    # Marking a key puts the playhead on it: its joint groups are shown, a whole pose ("all") at first.
    assert page.inner_text("#frame-label").startswith("frame 40") and page.is_visible("#key-joints")
    assert page.inner_text("#key-joints-title") == "the key at 40 keys"
    groups = httpx.get(server_url + "api/joint-groups").json()["groups"]
    boxes = page.locator("#group-boxes input")
    assert [boxes.nth(i).get_attribute("value") for i in range(boxes.count())] == [g["name"] for g in groups]
    assert page.is_checked("#group-boxes input[value=all]")
    whole = timeline_pixel(page, 40)
    page.check("#group-boxes input[value=legs]")
    assert not page.is_checked("#group-boxes input[value=all]")
    assert page.evaluate("window.kinetweenEditor.state.keys.map((k) => k.groups)") == [None, None, None, ["legs"]]
    assert page.inner_text("#key-list") == "keys at 0, 1, 2, 40 (legs)"
    hollow = timeline_pixel(page, 40)
    assert whole[0] > 200 and whole[2] < 80 and min(hollow) > 230, (whole, hollow)  # orange diamond, then hollow
    page.click("#group-boxes input[value=all]")  # "all" makes it whole again; then legs once more
    assert page.evaluate("window.kinetweenEditor.state.keys[3].groups") is None
    page.check("#group-boxes input[value=legs]")

    page.check("#fix-feet")
    page.select_option("#path-select", WALK)
    page.wait_for_function("window.kinetweenEditor.state.path !== null && window.kinetweenEditor.viewer.path")
    drawn = page.evaluate("window.kinetweenEditor.viewer.path.children[0].geometry.attributes.position.count")
    assert drawn == 60 and page.evaluate("window.kinetweenEditor.timeline.path") == [0, 59]

    page.click("#generate")
    info = wait_result(page, "inbetween")
    assert (info["frames"], info["keyframes"], info["joints"], info["path"], info["fixFeet"]) == \
        ("60", "0,1,2,40", "40:legs", WALK, "true")
    assert page.inner_text("#result-info").startswith(
        f"1 variant of 60 frames at 15 fps (4.00 s), key poses at 0, 1, 2, 40; legs at 40, root path of {WALK}.bvh "
        "with its facing, feet fixed")
    page.evaluate("window.kinetweenEditor.setFrame(40)")
    assert page.inner_text("#frame-label") == "frame 40 / 59 · 2.67 s / 3.93 s (key pose: legs)"
    assert page.evaluate("window.kinetweenEditor.viewer.path.children[0].geometry.attributes.position.count") == 60

    request = {"clip": WALK, "pose_frames": [0, 1, 2, 40], "at": [0, 1, 2, 40], "length": 60, "seed": 0,
               "sampler": "ddim", "num_inference_steps": 5, "num_samples": 1, "joints": {"40": ["legs"]},
               "path_clip": WALK, "path_facing": True, "fix_feet": True}
    api = httpx.post(server_url + "api/inbetween", json={**request, "fps": 30}, timeout=30).json()
    free = httpx.post(server_url + "api/inbetween", json={**{k: v for k, v in request.items() if k not in
                                                             ("joints", "path_clip", "path_facing", "fix_feet")},
                                                          "fps": 30}).json()
    assert api["motions"][0]["bvh"] != free["motions"][0]["bvh"]
    with page.expect_download() as dl:
        page.click("#download-bvh")
    assert Path(dl.value.path()).read_text() == api["motions"][0]["bvh"]
    assert page.problems == []

    # Every key partial: the server's message, and the result shown stays the last one.
    for f in (0, 1, 2):
        page.evaluate(f"window.kinetweenEditor.setFrame({f})")
        page.check("#group-boxes input[value=arms]")
    page.click("#generate")
    page.wait_for_function("document.getElementById('status').className === 'error'", timeout=30_000)
    assert page.inner_text("#status") == ("joints: at least one key frame must be a whole pose (the model places "
                                          "the motion from it)")
    assert page.get_attribute("#result-info", "data-joints") == "40:legs"
    # A 400 from POST /api/inbetween is logged by Chromium; through the job API the error is a failed job's.
    assert page.problems in ([], ["console error: Failed to load resource: the server responded with a status of "
                                  "400 (Bad Request)"])


def _check_screenshot(path: Path) -> None:
    from PIL import Image

    image = np.asarray(Image.open(path).convert("RGB")).astype(float)
    assert image.shape[:2] == (820, 1400)
    view = image[60:650, 260:1150]  # the 3D view: figures drawn, not a blank canvas
    assert view.std() > 8 and (np.abs(view - view.mean(axis=(0, 1))).sum(axis=2) > 60).mean() > 0.002


def test_bad_file_shows_the_server_message_and_changes_nothing(page):
    before = page.evaluate("window.kinetweenEditor.state.clip.id")
    page.set_input_files("#file-input", str(FIXTURES / "malformed" / "unclosed_brace.bvh"))
    page.wait_for_function("document.getElementById('status').className === 'error'", timeout=10_000)
    message = page.inner_text("#status")
    assert message.startswith("unclosed_brace.bvh:") and "\n" not in message
    assert page.evaluate("window.kinetweenEditor.state.clip.id") == before
    page.set_input_files("#file-input", str(FIXTURES / "real" / "dataset-1_bow_sad_001.bvh"))
    page.wait_for_function("window.kinetweenEditor.state.clip.id.startsWith('upload-')", timeout=10_000)
    assert page.inner_text("#status") == "loaded dataset-1_bow_sad_001.bvh"
    page.click("#generate")  # no key poses yet: the editor says so
    assert page.inner_text("#status") == "mark at least one key pose on the timeline first"
    # Chromium logs every 4xx response it fetches; the refused upload is the only problem there is.
    assert page.problems == ["console error: Failed to load resource: the server responded with a status of 400 "
                             "(Bad Request)"]
