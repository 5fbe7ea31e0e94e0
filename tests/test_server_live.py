"""``kinetween serve`` over real HTTP: 50 requests in parallel against one model (all answered, none mixed up),
the command itself (address line, Ctrl-C), and a busy port."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

pytest.importorskip("uvicorn")
httpx = pytest.importorskip("httpx")

from conftest import run_cli  # noqa: E402
from kinetween.server import listen, url_of  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")
WALK = "dataset-1_walk_happy_002"


@pytest.fixture(scope="module")
def live(model):
    """A server on a free port, in a thread of this process (the session's shipped model)."""
    import uvicorn

    from kinetween.server.app import create_app

    app = create_app(model)
    sock = listen("127.0.0.1", 0)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 120  # a loaded machine starts slowly; a met wait returns at once
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.02)
    assert server.started
    yield url_of(sock), app
    server.should_exit = True
    thread.join(10)
    sock.close()


def request_for(i: int) -> dict:
    """Ten different requests (seed, key frames, length), each sent five times; two sampling steps (what is
    checked is which answer each request gets, not the motion's quality)."""
    k = i % 10
    return {"clip": WALK, "keyframes": [0, 1, 2, 20 + k, 40 + k], "length": 45 + k, "seed": 100 + k,
            "num_inference_steps": 2, "include_positions": False}


def test_fifty_parallel_requests_all_answered_none_mixed_up(live):
    url, app = live
    with httpx.Client(base_url=url, timeout=60) as client:
        reference = {}
        for k in range(10):  # one at a time first: what each request must give
            r = client.post("/api/inbetween", json=request_for(k))
            assert r.status_code == 200, r.text
            reference[k] = r.json()["motions"][0]["bvh"]
        assert len(set(reference.values())) == 10
        before = app.state.server.requests

        def send(i):
            return i, client.post("/api/inbetween", json=request_for(i))

        t0 = time.perf_counter()
        with ThreadPoolExecutor(max_workers=50) as pool:
            answers = list(pool.map(send, range(50)))
        seconds = time.perf_counter() - t0
    assert len(answers) == 50
    for i, r in answers:
        assert r.status_code == 200, r.text
        out = r.json()
        req = request_for(i)
        assert (out["seed"], out["frames"], out["keyframes"]) == (req["seed"], req["length"], req["keyframes"])
        assert out["motions"][0]["bvh"] == reference[i % 10], f"request {i} got another request's motion"
    assert app.state.server.requests == before + 50
    print(f"50 parallel in-betweens in {seconds:.2f} s ({50 / seconds:.1f} per second)")


def test_bad_request_in_a_parallel_burst_changes_nothing(live):
    url, _ = live
    with httpx.Client(base_url=url, timeout=60) as client:
        before = client.get("/api/clips").json()
        with ThreadPoolExecutor(max_workers=8) as pool:
            answers = list(pool.map(lambda i: client.post("/api/inbetween", json=(
                request_for(i) if i % 2 else {"clip": WALK, "keyframes": [0, 500]})), range(16)))
        assert [r.status_code for r in answers] == [400, 200] * 8
        assert {r.json()["error"] for r in answers[::2]} == {
            "keyframes: frame 500 is past the end of the clip (68 frames at 15 fps from source frame 0)"}
        assert client.get("/api/clips").json() == before


def test_serve_command_prints_its_address_opens_the_editor_and_stops_on_ctrl_c(tmp_path):
    work, opened = tmp_path / "cwd", tmp_path / "opened.txt"
    work.mkdir()
    opener = tmp_path / "browser.sh"  # --open runs $BROWSER with the address (Python's webbrowser)
    opener.write_text(f'#!/bin/sh\necho "$1" > {opened}\n')
    opener.chmod(0o755)
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1", BROWSER=str(opener))
    proc = subprocess.Popen([sys.executable, "-m", "kinetween", "serve", "--port", "0", "--open"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=work)
    try:
        line = proc.stdout.readline()
        assert line.startswith("kinetween serve: http://127.0.0.1:"), line + proc.stderr.read()
        url = line.split()[2]
        health = httpx.get(url + "api/health", timeout=60).json()
        assert health["status"] == "ok"
        page = httpx.get(url, timeout=60)
        assert page.status_code == 200 and "kinetween editor" in page.text
        deadline = time.monotonic() + 60
        while not (opened.exists() and opened.read_text().strip()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert opened.read_text().strip() == url
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "kinetween serve: stopped" in out
    assert list(work.iterdir()) == []  # nothing written


def test_busy_port_is_one_line_before_the_model_loads(capsys):
    sock = listen("127.0.0.1", 0)
    try:
        port = sock.getsockname()[1]
        rc, _, err = run_cli(capsys, "serve", "--port", port)
    finally:
        sock.close()
    assert rc == 1
    assert err.startswith(f"kinetween: error: --port: cannot listen on 127.0.0.1:{port} (") and err.count("\n") == 1


def test_serve_arguments_are_checked(capsys):
    rc, _, err = run_cli(capsys, "serve", "--port", "70000")
    assert rc == 1 and "--port: must be from 0 to 65535, got 70000" in err
    rc, _, err = run_cli(capsys, "serve", "--max-upload-mb", "0")
    assert rc == 1 and "--max-upload-mb" in err
    for bad in ("0", "-1", "nan", "4000"):
        rc, _, err = run_cli(capsys, "serve", "--client-timeout", bad)
        assert rc == 1 and "--client-timeout" in err and err.count("\n") == 1, err
    rc, _, err = run_cli(capsys, "serve", "--host", "no such host.invalid", "--port", "0")
    assert rc == 1 and err.startswith("kinetween: error: --host: cannot resolve")
