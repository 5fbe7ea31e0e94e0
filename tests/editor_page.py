"""What the browser tests of the editor share (tests/test_editor_*.py): a server on a free port with the shipped
model, a page in Debian's Chromium driven by Playwright (the test module skips where either is missing), and
helpers to click the timeline and wait for a result."""

from __future__ import annotations

import os
import shutil
import threading
import time

import pytest

sync_api = pytest.importorskip("playwright.sync_api")
httpx = pytest.importorskip("httpx")
pytest.importorskip("uvicorn")
CHROMIUM = next((p for p in ("/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser"))
                 if p and os.path.exists(p)), None)
if CHROMIUM is None:
    pytest.skip("no system Chromium (apt-get install chromium)", allow_module_level=True)

from kinetween.server import listen, url_of  # noqa: E402

WALK, RUN, KICK = "dataset-1_walk_happy_002", "dataset-2_run_active_001", "dataset-1_kick_normal_001"
E = "window.kinetweenEditor"
# Headless, no GPU: SwiftShader gives WebGL; as root Chromium needs --no-sandbox; nothing reaches the network.
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--no-first-run", "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist"]


def start_server(model=None):
    """(url, stop): the editor's server with ``model`` (default: the shipped one, loaded here) on a free port,
    warmed by one in-between."""
    import uvicorn

    from kinetween.api import load_model
    from kinetween.server.app import create_app

    sock = listen("127.0.0.1", 0)
    server = uvicorn.Server(uvicorn.Config(create_app(model if model is not None else load_model()), log_level="warning"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.02)
    # One in-between first, as `kinetween bench` does: torch's first-call costs stay out of the timed click.
    warm = httpx.post(url_of(sock) + "api/inbetween", json={"clip": WALK, "keyframes": [0, 20]}, timeout=180)
    assert warm.status_code == 200, warm.text

    def stop():
        server.should_exit = True
        thread.join(10)
        sock.close()

    return url_of(sock), stop


def launch_browser():
    """A generator fixture body: Debian's Chromium started by Playwright (a test module shares one; each test gets
    a fresh context, with nothing stored from another)."""
    with sync_api.sync_playwright() as p:
        try:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        except Exception as err:  # a Chromium that does not start here is a missing browser, not a failure
            pytest.skip(f"Chromium at {CHROMIUM} does not start: {str(err).splitlines()[0]}")
        yield browser
        browser.close()


def open_page(browser, server_url):
    """A generator fixture body: the editor loaded and ready in a new context of ``browser``; page.problems lists
    console errors and page errors, page.dialogs the confirm() messages (each accepted unless page.dismiss is
    set)."""
    context = browser.new_context(viewport={"width": 1400, "height": 820}, accept_downloads=True)
    page = context.new_page()
    watch(page)
    page.goto(server_url)
    wait_ready(page)
    yield page
    context.close()


def watch(page):
    page.problems, page.dialogs, page.dismiss = [], [], False
    page.on("console", lambda m: page.problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: page.problems.append(f"page error: {e}"))

    def dialog(d):
        page.dialogs.append(d.message)
        d.dismiss() if page.dismiss else d.accept()

    page.on("dialog", dialog)


def wait_ready(page):
    page.wait_for_function(f"{E} && {E}.ready", timeout=180_000)


def timeline_point(page, frame: int, lane: str) -> tuple[float, float]:
    """Page coordinates of ``frame`` on the timeline's key lane (upper half) or scrub lane (lower half)."""
    box = page.locator("#timeline").bounding_box()
    x = page.evaluate(f"{E}.timeline.x({frame})")
    return box["x"] + x, box["y"] + box["height"] * (0.25 if lane == "keys" else 0.75)


def click_timeline(page, frame: int, lane: str, dx: float = 0.0) -> None:
    x, y = timeline_point(page, frame, lane)
    page.mouse.click(x + dx, y)


def drag(page, start, end, steps: int = 6) -> None:
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move(*end, steps=steps)
    page.mouse.up()


def open_clip(page, clip: str, length: int | None = None) -> None:
    page.select_option("#clip-select", clip)
    page.wait_for_function(f"{E}.state.clip && {E}.state.clip.id === '{clip}'")
    if length is not None:
        page.fill("#length", str(length))
        page.dispatch_event("#length", "change")
    page.focus("#play")  # the keyboard shortcuts go to the page, not to an input
    page.evaluate("document.activeElement.blur()")
    # Two animation frames: the timeline is laid out for the new clip before a test clicks it (on a loaded machine a
    # click sent sooner could land on the previous layout; seen once in a full run).
    page.evaluate("new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))")


def keys(page) -> list[int]:
    return page.evaluate(f"{E}.state.keys.map((k) => k.at)")


def wait_result(page, kind: str, previous: str | None = None) -> dict:
    page.wait_for_function("([kind, prev]) => { const d = document.getElementById('result-info').dataset; "
                           "return d.kind === kind && document.getElementById('result-info').textContent !== prev; }",
                           arg=[kind, previous], timeout=180_000)
    assert page.get_attribute("#status", "class") != "error", page.inner_text("#status")
    return page.evaluate("Object.assign({}, document.getElementById('result-info').dataset)")


def screenshot_to(page, name: str, tmp_path) -> str:
    """A screenshot in tmp_path, copied to editor_NAME.png beside the README's screenshot when
    KINETWEEN_EDITOR_SCREENSHOT (that screenshot's path, docs/editor.png) is set."""
    shot = tmp_path / f"editor_{name}.png"
    page.screenshot(path=str(shot))
    target = os.environ.get("KINETWEEN_EDITOR_SCREENSHOT")
    if target:
        shutil.copyfile(shot, os.path.join(os.path.dirname(os.path.abspath(target)), f"editor_{name}.png"))
    return str(shot)
