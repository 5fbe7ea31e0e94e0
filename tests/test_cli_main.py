"""What only the command's entry point can do (issue 30): a closed stdout is not an error, library warnings are
one ``kinetween: warning:`` line each, and a full disk names the file the command was writing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from conftest import run_cli

CLIPS = Path(__file__).resolve().parents[1] / "src" / "kinetween" / "assets" / "clips"
WALK = CLIPS / "dataset-1_walk_happy_002.bvh"
SRC = Path(__file__).resolve().parents[1] / "src"


def test_a_closed_stdout_is_silent():
    """``kinetween info walk.bvh | head -0``: no "kinetween: error: Broken pipe", the shell's 141."""
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    p = subprocess.Popen([sys.executable, "-m", "kinetween.cli", "info", str(WALK)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=env)
    p.stdout.close()  # the reader is gone before the first line
    err = p.stderr.read().decode()
    rc = p.wait(120)
    assert err == "" and rc == 141, (rc, err)


def test_warnings_are_one_line_each_and_once(tmp_path, capsys):
    path = tmp_path / "p.csv"
    path.write_text("".join(f"{f},{500 + 3.0 * f},{-300 + 1.0 * f}\n" for f in range(10, 30)))
    rc, _, err = run_cli(capsys, "inbetween", "--clip", WALK, "--keyframes", "0-9", "--length", "30", "--path", path,
                         "--out", tmp_path / "o.bvh", "--gif", "--samples", "2", "--method", "interpolation")
    assert rc == 0, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "UserWarning" not in err and "warnings.warn" not in err
    starts = [ln for ln in lines if "path: it starts" in ln]
    assert len(starts) == 1 and starts[0].startswith("kinetween: warning: path: it starts"), err


def test_a_full_disk_in_blender_addon_names_the_file(tmp_path, capsys):
    import resource
    import signal

    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1000, hard))
    try:
        rc, _, err = run_cli(capsys, "blender-addon", "--out", tmp_path / "addon.zip")
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 1 and len(lines) == 1 and str(tmp_path / "addon.zip") in lines[0] and "no space left" in lines[0], err
    assert not list(tmp_path.iterdir())
