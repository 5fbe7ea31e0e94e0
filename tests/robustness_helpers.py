"""What the robustness tests of issue 17 share (test_robustness.py, test_robustness_bombs.py,
test_robustness_values.py, test_robustness_jobs.py, test_robustness_disk.py): the sample clips, the check that a
failure is one clean line naming what was wrong, a folder's files by name, a copy of the walk in a fresh folder
(the ``work`` fixture), a time and memory bound on a block, and a clip text with another frame time."""

from __future__ import annotations

import shutil
import time
import tracemalloc
from contextlib import contextmanager
from pathlib import Path

import pytest


FIXTURES = Path(__file__).parent / "fixtures"
REAL = FIXTURES / "real"
WALK = REAL / "dataset-1_walk_happy_002.bvh"
SYNTH = FIXTURES / "synthetic_root_positions.bvh"
FAST = ["--num-inference-steps", "2"]


def assert_clean(rc, err, *needles):
    assert rc in (1, 2), (rc, err)
    lines = [ln for ln in err.strip().replace("\r", "\n").splitlines() if ln and "%|" not in ln]  # (progress bars)
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("kinetween"), err
    for n in needles:
        assert n in lines[0], (n, lines[0])


def listing(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.fixture(name="work")
def work_fixture(tmp_path):
    """A copy of the walk, in.bvh, in a fresh folder: (the folder, the copy)."""
    clip = tmp_path / "in.bvh"
    shutil.copy(WALK, clip)
    return tmp_path, clip


@contextmanager
def bounded(seconds: float, megabytes: float | None = None):
    """The block must finish within ``seconds`` and allocate at most ``megabytes`` at its peak (tracemalloc,
    which numpy reports to; it slows Python code down several times, so time-only checks leave it off)."""
    if megabytes is not None:
        tracemalloc.start()
    t0 = time.perf_counter()
    try:
        yield
    finally:
        peak = tracemalloc.get_traced_memory()[1] / 1e6 if megabytes is not None else 0.0
        if megabytes is not None:
            tracemalloc.stop()
    elapsed = time.perf_counter() - t0
    assert elapsed < seconds, f"took {elapsed:.1f} s"
    assert megabytes is None or peak < megabytes, f"peak {peak:.0f} MB"


def _with_frame_time(text: str, frame_time: str) -> str:
    head, sep, rest = text.partition("Frame Time:")
    return head + sep + " " + frame_time + "\n" + rest.split("\n", 1)[1]
