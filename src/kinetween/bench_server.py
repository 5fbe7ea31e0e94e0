"""``kinetween bench`` figures for interactive use: start-up of the commands, and ``kinetween serve``'s round trip
and throughput.

Start-up (``startup_speed``): wall seconds from process start to exit of ``python -m kinetween ...`` (what the
``kinetween`` script runs), and whether the command imported torch; ``serve``: seconds until it prints its
address (model loaded, socket listening) and until ``/api/health`` answers.

Server (``server_speed``): a server on a free port of this machine, in this process; one 75-frame in-between of
a shipped clip (key frames 0-9 and 65-74, the default sampler, BVH and joint positions in the answer, as the
editor asks) timed from request to parsed answer over HTTP, and requests per second with 1, 4, ... clients
sending at once (one model behind a lock: the throughput of one in-between at a time).
"""

from __future__ import annotations

import http.client
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from kinetween.assets import SAMPLE_CLIP

CLIP = SAMPLE_CLIP
KEYS = "0-9,65-74"
# Runs a command as `kinetween` does, then reports on stderr whether torch was imported.
_WRAPPER = """import sys
from kinetween.cli import main
try:
    rc = main(sys.argv[1:])
except SystemExit as exit:  # --help
    rc = exit.code
sys.stderr.write("\\nkinetween-bench: torch imported: %s\\n" % ("torch" in sys.modules))
sys.exit(rc)
"""


def _command(argv) -> list[str]:
    return [sys.executable, "-c", _WRAPPER, *map(str, argv)]


def _torch_imported(stderr: str) -> bool | None:
    lines = [ln for ln in stderr.splitlines() if ln.startswith("kinetween-bench: torch imported: ")]
    return lines[-1].endswith("True") if lines else None


def _env() -> dict:
    return dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"), PYTHONUNBUFFERED="1")


def time_command(argv, runs: int, cwd) -> dict:
    """Median and best wall seconds of ``kinetween ARGV`` over ``runs``, and whether it imported torch."""
    times, torch_imported = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        proc = subprocess.run(_command(argv), capture_output=True, text=True, env=_env(), cwd=cwd, timeout=600)
        times.append(time.perf_counter() - t0)
        if proc.returncode != 0:
            raise RuntimeError(f"bench: kinetween {' '.join(map(str, argv))} failed: {proc.stderr.strip()[-300:]}")
        torch_imported = _torch_imported(proc.stderr)
    return {"median": statistics.median(times), "best": min(times), "runs": runs, "torch_imported": torch_imported}


def time_serve(runs: int, cwd) -> dict:
    """Seconds from starting ``kinetween serve --port 0`` to its address line and to its first answer."""
    ready, answered, torch_imported = [], [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        proc = subprocess.Popen(_command(["serve", "--port", "0"]), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, env=_env(), cwd=cwd)
        try:
            line = proc.stdout.readline()
            ready.append(time.perf_counter() - t0)
            if not line.startswith("kinetween serve: http://"):
                raise RuntimeError(f"bench: kinetween serve did not start: {line}{proc.stderr.read()[-300:]}")
            host, port = line.split()[2].removeprefix("http://").rstrip("/").rsplit(":", 1)
            conn = http.client.HTTPConnection(host, int(port), timeout=30)
            conn.request("GET", "/api/health")
            if conn.getresponse().status != 200:
                raise RuntimeError("bench: kinetween serve: /api/health did not answer 200")
            answered.append(time.perf_counter() - t0)
            conn.close()
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=30)
            torch_imported = _torch_imported(err)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return {"ready_s": statistics.median(ready), "first_answer_s": statistics.median(answered), "runs": runs,
            "torch_imported": torch_imported}


def startup_speed(runs: int = 3) -> dict:
    """Wall seconds of the commands an animator starts by hand (see the module docstring)."""
    with tempfile.TemporaryDirectory(prefix="kinetween-bench-") as tmp:
        out = {"help": time_command(["--help"], runs, tmp),
               "info": time_command(["info", CLIP], runs, tmp),
               "convert": time_command(["convert", CLIP, Path(tmp) / "c.bvh"], runs, tmp),
               "inbetween": time_command(["inbetween", "--clip", CLIP, "--keyframes", KEYS, "--out",
                                          Path(tmp) / "o.bvh"], runs, tmp),
               "serve": time_serve(runs, tmp)}
    return out


# --------------------------------------------------------------------------------------- the server

class _LiveServer:
    """``kinetween serve``'s application on a free port of this machine, served from a thread of this process."""

    def __init__(self, model):
        import uvicorn

        from kinetween.server import listen
        from kinetween.server.app import create_app

        self.sock = listen("127.0.0.1", 0)
        self.port = self.sock.getsockname()[1]
        self.server = uvicorn.Server(uvicorn.Config(create_app(model), log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)

    def __enter__(self):
        self.thread.start()
        deadline = time.monotonic() + 60
        while not self.server.started and time.monotonic() < deadline:
            time.sleep(0.01)
        if not self.server.started:
            raise RuntimeError("bench: the server did not start")
        return self

    def __exit__(self, *exc):
        self.server.should_exit = True
        self.thread.join(10)
        self.sock.close()


def _post(conn: http.client.HTTPConnection, path: str, body: dict) -> dict:
    conn.request("POST", path, body=json.dumps(body), headers={"Content-Type": "application/json"})
    response = conn.getresponse()
    data = response.read()
    if response.status != 200:
        raise RuntimeError(f"bench: POST {path}: HTTP {response.status}: {data[:300]!r}")
    return json.loads(data)


def server_speed(model=None, requests: int = 20, clients=(1, 4, 16), checkpoint=None) -> dict:
    """Round trip (median of ``requests``) and throughput (requests per second for each client count)."""
    if model is None:
        from kinetween.api import load_model

        model = load_model(checkpoint)
    body = {"clip": CLIP.stem, "keyframes": KEYS, "length": 75, "seed": 0}
    with _LiveServer(model) as live:
        conn = http.client.HTTPConnection("127.0.0.1", live.port, timeout=120)
        _post(conn, "/api/inbetween", body)  # warm-up: first-call costs stay out of the figures
        wall, inside = [], []
        for i in range(requests):
            t0 = time.perf_counter()
            answer = _post(conn, "/api/inbetween", dict(body, seed=i))
            wall.append(time.perf_counter() - t0)
            inside.append(answer["seconds"])
        conn.close()
        throughput = []
        for n in clients:
            total = max(requests, 2 * n)

            def one(i):
                c = http.client.HTTPConnection("127.0.0.1", live.port, timeout=300)
                try:
                    return _post(c, "/api/inbetween", dict(body, seed=i))["seed"] == i
                finally:
                    c.close()

            t0 = time.perf_counter()
            with ThreadPoolExecutor(max_workers=n) as pool:
                right = sum(pool.map(one, range(total)))
            seconds = time.perf_counter() - t0
            throughput.append({"clients": n, "requests": total, "seconds": seconds, "per_second": total / seconds,
                               "all_answered": right == total})
    size = len(json.dumps(answer))
    return {"round_trip_s": statistics.median(wall), "round_trip_best_s": min(wall),
            "generate_s": statistics.median(inside), "requests": requests, "answer_bytes": size,
            "throughput": throughput}


def format_lines(result: dict) -> list[str]:
    """The report's lines for the "startup" and "server" sections."""
    lines = []
    s = result.get("startup")
    if s:
        def cell(name):
            r = s[name]
            return f"{name} {r['median']:.2f} s{' (imports torch)' if r['torch_imported'] else ''}"

        lines += ["", f"Start-up, wall seconds from process start to exit (median of {s['help']['runs']}): "
                  + ", ".join(cell(n) for n in ("help", "info", "convert", "inbetween")),
                  f"kinetween serve: address printed after {s['serve']['ready_s']:.2f} s, first answer after "
                  f"{s['serve']['first_answer_s']:.2f} s"]
    v = result.get("server")
    if v:
        tp = ", ".join(f"{t['clients']} client{'s' if t['clients'] > 1 else ''} {t['per_second']:.1f}/s"
                       for t in v["throughput"])
        lines += [f"kinetween serve, one 75-frame in-between over HTTP (default sampler, BVH + joint positions, "
                  f"{v['answer_bytes'] / 1e3:.0f} kB): round trip {v['round_trip_s'] * 1e3:.0f} ms (median of "
                  f"{v['requests']}; generating {v['generate_s'] * 1e3:.0f} ms of it); throughput {tp}"]
    return lines
