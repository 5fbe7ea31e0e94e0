"""``kinetween serve`` as a process, over raw sockets: idle and slow connections are closed, a client that goes
away stops its work, ``--allow-host``, and the peak memory of the process after the heaviest accepted requests."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("uvicorn")
httpx = pytest.importorskip("httpx")

from kinetween.server import limits  # noqa: E402
from kinetween.server.clips import SHIPPED_CLIPS  # noqa: E402

WALK, KICK = "dataset-1_walk_happy_002", "dataset-1_kick_normal_001"
SRC = Path(__file__).resolve().parent.parent / "src"


CLIENT_TIMEOUT_S = 1.0  # --client-timeout of the server the timeout test talks to (the default is 10 s)


def start_serve(*options):
    """(url, process) of ``kinetween serve --port 0 OPTIONS`` in a process of its own, once it answers."""
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "kinetween.cli", "serve", "--port", "0", *options],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    url = None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and url is None:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
        found = re.search(r"kinetween serve: (http://\S+/) ", line)
        url = found.group(1) if found else None
    if url is None:
        proc.kill()
    assert url, "the server did not start"
    return url, proc


def stop_serve(proc):
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.fixture(scope="module")
def served():
    """(url, pid) of ``kinetween serve --port 0 --allow-host my.example`` in a process of its own."""
    url, proc = start_serve("--allow-host", "my.example")
    # the first model call of a process takes seconds (torch's first use) and cannot stop in between: made here
    warm = httpx.post(url + "api/inbetween", json={"clip": WALK, "keyframes": [0, 20]}, timeout=120)
    assert warm.status_code == 200
    yield url, proc.pid
    stop_serve(proc)


@pytest.fixture
def impatient():
    """The url of ``kinetween serve --client-timeout CLIENT_TIMEOUT_S``: the timeouts of the default's 10 s."""
    url, proc = start_serve("--client-timeout", str(CLIENT_TIMEOUT_S))
    yield url
    stop_serve(proc)


def address(url):
    host, port = re.match(r"http://([^/:]+):(\d+)/", url).groups()
    return host, int(port)


def drain(sock: socket.socket) -> tuple[bytes, bool]:
    """(what the server has sent on ``sock`` since the last call, whether it has closed it), without waiting."""
    sock.setblocking(False)
    got = b""
    try:
        while True:
            data = sock.recv(65536)
            if not data:
                return got, True
            got += data
    except (ConnectionResetError, BrokenPipeError):
        return got, True
    except BlockingIOError:
        return got, False


def test_idle_and_slow_connections_are_closed(impatient):
    """Idle connections, a request head that trickles in a byte at a time and a body too slow are all closed
    after --client-timeout (the slow body answered 408) though they keep sending; the server answers on. They
    are given ten times the timeout: a connection whose clock each byte reset would stay open."""
    url = impatient
    addr = address(url)
    idle = [socket.create_connection(addr) for _ in range(30)]
    slow_head = [socket.create_connection(addr) for _ in range(10)]
    slow_body = [socket.create_connection(addr) for _ in range(5)]
    for s in slow_head:
        s.sendall(b"GET /api/health HTTP/1.1\r\nHost: localhost\r\n")
    for s in slow_body:
        s.sendall(b"POST /api/clips HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n"
                  b"Content-Length: 1000000\r\n\r\n{")
    kept = httpx.Client(base_url=url)
    assert kept.get("/api/health").status_code == 200  # a kept-alive connection, idle after its answer
    t0 = time.monotonic()
    still_open, answers = set(idle + slow_head + slow_body), dict.fromkeys(slow_body, b"")
    while still_open and time.monotonic() - t0 < 10 * CLIENT_TIMEOUT_S:  # trickle: a byte each 0.1 s
        for s in still_open & set(slow_head + slow_body):
            try:
                s.sendall(b"X" if s in slow_head else b" ")
            except OSError:
                pass
        time.sleep(0.1)
        for s in list(still_open):
            got, closed = drain(s)
            answers[s] = answers.get(s, b"") + got
            if closed:
                still_open.discard(s)
    left = [len(still_open & set(group)) for group in (idle, slow_head, slow_body)]
    assert left == [0, 0, 0], f"still open after {10 * CLIENT_TIMEOUT_S:g} s: idle, slow head, slow body {left}"
    for s in slow_body:
        assert answers[s].startswith(b"HTTP/1.1 408"), answers[s]
        assert b"too slow" in answers[s]
    assert httpx.get(url + "api/health").status_code == 200  # the server itself answers on
    kept.close()
    for s in idle + slow_head + slow_body:
        s.close()


def test_client_going_away_stops_its_work(served):
    url, _ = served
    body = json.dumps({"clip": WALK, "keyframes": [0, 40], "length": 3000, "num_inference_steps": 20,
                       "include_positions": False, "include_bvh": False}).encode()
    s = socket.create_connection(address(url))
    s.sendall(b"POST /api/inbetween HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n"
              + f"Content-Length: {len(body)}\r\n\r\n".encode() + body)
    deadline = time.monotonic() + 60
    while not httpx.get(url + "api/health").json()["running"] and time.monotonic() < deadline:
        time.sleep(0.05)
    assert httpx.get(url + "api/health").json()["running"]
    time.sleep(0.5)
    s.close()
    t0 = time.monotonic()
    while httpx.get(url + "api/health").json()["running"] and time.monotonic() - t0 < 10:
        time.sleep(0.05)
    assert not httpx.get(url + "api/health").json()["running"] and time.monotonic() - t0 < 1.5


def test_allow_host(served):
    url, _ = served
    assert httpx.get(url + "api/health", headers={"Host": "my.example:8765"}).status_code == 200
    r = httpx.get(url + "api/health", headers={"Host": "evil.example"})
    assert r.status_code == 403 and "evil.example" in r.json()["error"]


def peak_rss_mb(pid: int) -> float:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"VmHWM:\s+(\d+) kB", status).group(1)) / 1024


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the peak RSS from /proc")
def test_peak_memory_under_a_gigabyte_after_the_heaviest_accepted_requests(served):
    """The largest clip an upload may be; then at once: that clip read back twice at the highest fps the response
    budget accepts, the largest in-between response and a long model in-between (three responses over the
    budget's heavy share at once, so that a server which made them side by side would show it): the process's
    peak RSS stays under 1 GB."""
    from concurrent.futures import ThreadPoolExecutor

    url, pid = served
    budget = limits.MAX_RESPONSE_JOINT_FRAMES
    J = 22
    text = (SHIPPED_CLIPS / f"{WALK}.bvh").read_text()
    head, _, body = text.partition("MOTION\n")
    rows = [" ".join(str(round(float(v))) for v in line.split()) for line in body.splitlines()[2:]]
    frames = int(15.5e6 / (sum(map(len, rows)) / len(rows) + 1))  # short integers: about the most frames in 16 MB
    rows = (rows * (frames // len(rows) + 1))[:frames]
    text = head + f"MOTION\nFrames: {frames}\nFrame Time: 0.0333333\n" + "\n".join(rows) + "\n"
    assert 14 << 20 < len(text) < 16 << 20 and frames * J < budget
    print(f"peak RSS of the warmed server: {peak_rss_mb(pid):.0f} MB")
    with httpx.Client(base_url=url, timeout=600) as c:
        up = c.post("/api/clips", json={"name": "long.bvh", "bvh": text})
        assert up.status_code == 201, up.text
        clip = up.json()["id"]
        del text, rows
        print(f"peak RSS after the upload: {peak_rss_mb(pid):.0f} MB")
        fps = 30.0 * (budget // J) / frames * 0.999
        samples = budget // (10000 * J)
        assert samples * 10000 * J > limits.HEAVY_JOINT_FRAMES and frames * J > limits.HEAVY_JOINT_FRAMES
        read = ("GET", f"/api/clips/{clip}?fps={fps:.4f}", None)
        big = ("POST", "/api/inbetween", {"clip": WALK, "keyframes": [0, 40], "length": 10000,
                                          "num_samples": samples, "method": "interpolation"})
        model = ("POST", "/api/inbetween", {"clip": WALK, "keyframes": [0, 40], "length": 1500, "num_samples": 5})
        with ThreadPoolExecutor(4) as pool:
            answers = list(pool.map(lambda r: c.request(r[0], r[1], json=r[2]), [read, read, big, model]))
        assert [a.status_code for a in answers] == [200] * 4, [a.text[:300] for a in answers if a.status_code != 200]
        assert answers[0].json()["motion"]["frames"] * J <= budget
        assert len(answers[2].json()["motions"]) == samples and len(answers[3].json()["motions"]) == 5
        del answers
        print(f"peak RSS after the two read-backs, the largest in-between response and a model in-between at "
              f"once: {peak_rss_mb(pid):.0f} MB")
        kick = c.get(f"/api/clips/{KICK}?fps={fps:.4f}")
        assert kick.status_code == 200
        refused = c.get(f"/api/clips/{clip}?fps={fps * 1.01:.4f}")
        assert refused.status_code == 413
    peak = peak_rss_mb(pid)
    print(f"peak RSS of the server process: {peak:.0f} MB")
    assert peak < 1024, f"peak RSS {peak:.0f} MB"
