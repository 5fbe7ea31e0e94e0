"""What the add-on's Blender tests share (test_blender_addon.py, test_blender_rig.py): where Blender is, a
``kinetween serve`` on a free port, HTTP to it, and one Blender run of a script with the add-on's zip installed
in a fresh profile."""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from kinetween.cli import main

BLENDER = os.environ.get("KINETWEEN_BLENDER") or shutil.which("blender")
# Or a Python with Blender as a module (pip install bpy==4.5.*, Python 3.11): the 4.4+ action API without a build.
BPY_PYTHON = os.environ.get("KINETWEEN_BPY_PYTHON")
KINETWEEN = Path(sys.executable).with_name("kinetween")
LOCAL = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # never through an HTTP proxy

needs_blender = [pytest.mark.blender,
                 pytest.mark.skipif(BLENDER is None and BPY_PYTHON is None,
                                    reason="Blender not found (not on PATH, KINETWEEN_BLENDER and KINETWEEN_BPY_PYTHON "
                                    "unset); install Debian's blender package to run these")]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def post(address, path, body):
    req = urllib.request.Request(address + path, data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json"})
    with LOCAL.open(req, timeout=120) as r:
        return json.loads(r.read())


@pytest.fixture(scope="module", name="server")
def serve_fixture():
    """``kinetween serve`` (the shipped model) on a free port; stopped by its PID."""
    port = free_port()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "no_proxy": "127.0.0.1"}
    proc = subprocess.Popen([str(KINETWEEN), "serve", "--port", str(port)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    address = f"http://127.0.0.1:{port}"
    try:
        for _ in range(300):
            try:
                LOCAL.open(address + "/api/health", timeout=1).read()
                break
            except OSError:
                assert proc.poll() is None, proc.stderr.read()
                time.sleep(0.1)
        yield address
    finally:
        proc.terminate()
        proc.wait(10)


def run_blender(script: Path, args: dict, tmp: Path) -> dict:
    """``script`` in a fresh Blender (its own user folders under ``tmp``) with ``args`` (plus "zip": the add-on
    built by the CLI, "kinetween": the command, "out": where the script writes its JSON, "tests": this folder, for
    ``blender_addon_setup``); what it wrote."""
    assert main(["blender-addon", "--out", str(tmp / "kinetween_blender.zip")]) == 0
    args = {**args, "zip": str(tmp / "kinetween_blender.zip"), "out": str(tmp / "out.json"),
            "kinetween": str(KINETWEEN), "tests": str(Path(__file__).resolve().parent)}
    env = {**os.environ, "BLENDER_USER_CONFIG": str(tmp / "config"), "BLENDER_USER_SCRIPTS": str(tmp / "scripts"),
           "OMP_NUM_THREADS": "1"}
    command = [BPY_PYTHON, str(script)] if BPY_PYTHON else \
        [BLENDER, "-b", "--factory-startup", "--python", str(script)]
    proc = subprocess.run(command + ["--", json.dumps(args)], capture_output=True, text=True, timeout=300, env=env,
                          check=False)
    assert proc.returncode == 0 and (tmp / "out.json").exists(), proc.stdout[-3000:] + proc.stderr[-3000:]
    out = json.loads((tmp / "out.json").read_text())
    assert "exception" not in out, out["exception"]
    assert (tmp / "scripts" / "addons" / "kinetween_addon" / "__init__.py").exists()  # installed in the temp profile
    return out


def to_blender(p):
    """(..., 3) Y-up points -> Blender's Z-up (x, -z, y)."""
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)
