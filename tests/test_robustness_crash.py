"""Issue 17, case 7, crash windows: a kill in the checkpoint folder swap loses nothing (a plain train recovers the
checkpoint and refuses, --resume continues; the swap is one atomic exchange and its fallback recovers); prepare's
workers die with a killed parent, and prepare replaces what an interrupted prepare left but still refuses a
folder of other files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from conftest import run_cli
from checkpoint_helpers import WALK, one_line
from checkpoint_helpers import run_copy_fixture, tiny_run_fixture  # noqa: F401 (fixtures)


# --- 7. crash windows --------------------------------------------------------------------------------------

def test_a_kill_between_the_renames_of_the_swap_is_recovered_and_nothing_deleted(run_copy, sample_dataset, capsys):
    """The state a kill between ``last -> .last.old`` and ``tmp -> last`` left (old code, or a system without an
    atomic exchange): no last/, the checkpoint in .last.old, a half-written temp folder."""
    last = run_copy / "last"
    os.replace(last, run_copy / ".last.old")
    (run_copy / ".last.tmpabc123").mkdir()
    (run_copy / ".last.tmpabc123" / "config.json").write_text("{half")
    (run_copy / ".last.tmp999999-xyz").mkdir()  # a pid that is not running
    # A plain train refuses (the run is there), and deletes nothing.
    rc, _, err = run_cli(capsys, "train", "--data", sample_dataset, "--out", run_copy, "--config", "tiny", "--steps", "3")
    assert rc == 1 and "already there" in one_line(err)
    assert (run_copy / "last" / "config.json").is_file()
    assert not (run_copy / ".last.old").exists()
    assert not list(run_copy.glob(".last.tmp*"))
    step = json.loads((last / "state.json").read_text())["info"]["step"]
    assert step == 2
    # --resume continues from the recovered checkpoint.
    rc, out, err = run_cli(capsys, "train", "--data", sample_dataset, "--out", run_copy, "--config", "tiny", "--resume",
                       "--steps", "3")
    assert rc == 0, err
    assert json.loads((last / "state.json").read_text())["info"]["step"] == 3


def test_resume_recovers_from_dot_old_too(run_copy, sample_dataset, capsys):
    os.replace(run_copy / "last", run_copy / ".last.old")
    rc, _, err = run_cli(capsys, "train", "--data", sample_dataset, "--out", run_copy, "--config", "tiny", "--resume",
                     "--steps", "3")
    assert rc == 0, err
    assert json.loads((run_copy / "last" / "state.json").read_text())["info"]["step"] == 3
    assert not (run_copy / ".last.old").exists()


def test_the_folder_swap_is_one_atomic_exchange_and_its_fallback_recovers(tmp_path, monkeypatch):
    import kinetween.folderio as folderio

    path = tmp_path / "ck"
    folderio.write_dir_atomic(path, {"a.txt": lambda p: p.write_text("old")})
    renames = []
    real_replace = os.replace
    monkeypatch.setattr(folderio.os, "replace", lambda a, b: (renames.append((a, b)), real_replace(a, b))[1])
    folderio.write_dir_atomic(path, {"a.txt": lambda p: p.write_text("new")})
    assert (path / "a.txt").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["ck"]
    if folderio._exchange(tmp_path, tmp_path) is not False:  # (Linux: renameat2 exists)
        assert renames == []  # no rename at all: one exchange

    # Without an exchange: a crash right after the first rename leaves .ck.old; recover_dir restores it.
    monkeypatch.setattr(folderio, "_exchange", lambda a, b: False)
    calls = []

    def crash_second(a, b):
        calls.append((a, b))
        if len(calls) == 2:
            raise KeyboardInterrupt  # a kill, as far as the folder is concerned
        real_replace(a, b)

    monkeypatch.setattr(folderio.os, "replace", crash_second)
    with pytest.raises(KeyboardInterrupt):
        folderio.write_dir_atomic(path, {"a.txt": lambda p: p.write_text("newer")})
    monkeypatch.setattr(folderio.os, "replace", real_replace)
    assert not path.exists() and (tmp_path / ".ck.old").is_dir()
    folderio.recover_dir(path)
    assert (path / "a.txt").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["ck"]


WORKER_PARENT = textwrap.dedent("""
    import os, sys, time
    from concurrent.futures import ProcessPoolExecutor
    from kinetween.data.prepare import _die_with_parent
    pool = ProcessPoolExecutor(2, initializer=_die_with_parent, initargs=(os.getpid(),))
    futures = [pool.submit(time.sleep, 120) for _ in range(2)]
    time.sleep(0.5)
    print(" ".join(str(p) for p in pool._processes), flush=True)
    time.sleep(120)
""")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
def test_prepare_workers_die_with_a_killed_parent():
    env = dict(os.environ, OMP_NUM_THREADS="1")
    parent = subprocess.Popen([sys.executable, "-c", WORKER_PARENT], stdout=subprocess.PIPE, text=True, env=env)
    try:
        workers = [int(p) for p in parent.stdout.readline().split()]
        assert len(workers) == 2 and all(_alive(p) for p in workers)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.time() + 60  # met at once when the workers die; generous for a loaded machine
        while time.time() < deadline and any(_alive(p) for p in workers):
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers)
    finally:
        parent.kill()
        parent.wait()


def test_prepare_uses_the_worker_guard(monkeypatch, tmp_path):
    import kinetween.data.prepare as prep

    seen = {}

    class Pool(prep._Serial):
        def __init__(self, workers, **kwargs):
            seen.update(kwargs)

    monkeypatch.setattr(prep, "ProcessPoolExecutor", Pool)
    clips = sorted((Path(__file__).parent / "fixtures" / "real").glob("*.bvh"))[:2]
    prep.prepare(clips, tmp_path / "ds", workers=2, progress=False, window=20)
    assert seen["initializer"] is prep._die_with_parent and seen["initargs"] == (os.getpid(),)


@pytest.mark.parametrize("leftover", [["arrays.npz"], ["arrays.npz", ".meta.json.123-abc.tmp"],
                                      ["arrays.npz", "meta.json-corrupt"]])
def test_prepare_replaces_what_an_interrupted_prepare_left(tmp_path, leftover):
    from kinetween.data.dataset import load_dataset
    from kinetween.data.prepare import prepare

    out = tmp_path / "ds"
    out.mkdir()
    for name in leftover:
        (out / name.replace("-corrupt", "")).write_text("{half" if "corrupt" in name else "half")
    clips = sorted((Path(__file__).parent / "fixtures" / "real").glob("*.bvh"))[:2]
    prepare(clips, out, workers=1, progress=False, window=20)
    assert sorted(p.name for p in out.iterdir()) == ["arrays.npz", "meta.json"]
    assert load_dataset(out).window == 20


def test_prepare_still_refuses_a_folder_of_other_files(tmp_path):
    from kinetween.data.prepare import prepare
    from kinetween.errors import DatasetError

    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "thesis.tex").write_text("mine")
    with pytest.raises(DatasetError, match="refusing to overwrite"):
        prepare([WALK], tmp_path / "ds", workers=1, progress=False)
    assert (tmp_path / "ds" / "thesis.tex").read_text() == "mine"
