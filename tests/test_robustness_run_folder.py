"""Issue 17, cases 8 and 10 for the run folder: the run-folder lock (a second run is refused naming the holder, the
lock holds across processes and dies with its holder), a failed train or a zero-step one leaves no run folder,
checkpoint files and folders follow the umask, and a full disk during a checkpoint save or a new run is one line
that keeps the old checkpoint or leaves nothing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from conftest import file_mode, run_cli, tiny_config
from kinetween.errors import KinetweenError
from checkpoint_helpers import SHIPPED, one_line
from checkpoint_helpers import run_copy_fixture, tiny_run_fixture  # noqa: F401 (fixtures)


# --- 8. the run-folder lock --------------------------------------------------------------------------------

def test_a_second_run_on_a_locked_folder_is_refused_naming_the_holder(run_copy, sample_dataset, capsys):
    from kinetween.folderio import RunLock
    from kinetween.training.loop import train

    before = (run_copy / "log.csv").read_text()
    with RunLock(run_copy):
        with pytest.raises(KinetweenError, match=rf"in use by process {os.getpid()} on "):
            train(tiny_config(3), sample_dataset, run_copy, resume=True, progress=False)
        rc, _, err = run_cli(capsys, "train", "--data", sample_dataset, "--out", run_copy, "--config", "tiny", "--resume",
                         "--steps", "3")
        assert rc == 1 and f"process {os.getpid()}" in one_line(err)
    assert (run_copy / "log.csv").read_text() == before  # no duplicate rows
    train(tiny_config(3), sample_dataset, run_copy, resume=True, progress=False)  # released: runs
    rows = (run_copy / "log.csv").read_text().splitlines()
    assert len(rows) == len(set(rows))


LOCK_HOLDER = textwrap.dedent("""
    import sys, time
    from kinetween.folderio import RunLock
    with RunLock(sys.argv[1]):
        print("locked", flush=True)
        time.sleep(60)
""")


def test_the_lock_holds_across_processes_and_dies_with_its_holder(tmp_path):
    from kinetween.folderio import RunLock

    holder = subprocess.Popen([sys.executable, "-c", LOCK_HOLDER, str(tmp_path / "run")], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(KinetweenError, match=rf"in use by process {holder.pid} "):
            RunLock(tmp_path / "run").acquire()
        holder.send_signal(signal.SIGKILL)
        holder.wait(10)
        with RunLock(tmp_path / "run"):
            pass  # the kernel released it with the process
    finally:
        holder.kill()
        holder.wait()


def test_a_failed_train_leaves_no_run_folder(tmp_path, capsys):
    rc, _, err = run_cli(capsys, "train", "--data", tmp_path / "none", "--out", tmp_path / "run", "--config", "tiny")
    assert rc == 1 and "none" in one_line(err)
    assert not (tmp_path / "run").exists()


def test_steps_zero_is_refused_by_the_library_too(sample_dataset, tmp_path):
    import dataclasses

    from kinetween.errors import ConfigError
    from kinetween.training.loop import train

    cfg = tiny_config(2)
    with pytest.raises(ConfigError, match="steps"):
        train(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=0)), sample_dataset, tmp_path / "r")
    assert not (tmp_path / "r").exists()


# --- 10. modes ---------------------------------------------------------------------------------------------

def test_checkpoint_files_and_folders_follow_the_umask(tmp_path):
    from kinetween.config import config_from_json
    from kinetween.training.checkpoint import load_ema, read_config, save_checkpoint

    old = os.umask(0o022)
    try:
        meta = read_config(SHIPPED)
        out = tmp_path / "ck"
        out.mkdir()
        os.chmod(out, 0o700)
        save_checkpoint(out, config=config_from_json(meta["config"]), data=meta["data"],
                        ema_state=load_ema(SHIPPED), info={})
        assert file_mode(out) == 0o755
        for p in out.iterdir():
            assert file_mode(p) == 0o644, p.name
    finally:
        os.umask(old)


def test_a_full_disk_during_a_checkpoint_save_is_one_line_and_keeps_the_old_one(run_copy, sample_dataset, capsys):
    import resource

    before = {p.name: p.read_bytes() for p in (run_copy / "last").iterdir()}
    limit = (run_copy / "last" / "train_state.safetensors").stat().st_size // 2
    assert limit > max(p.stat().st_size for p in [run_copy / "log.csv", run_copy / "last" / "config.json"])
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        rc, _, err = run_cli(capsys, "train", "--data", sample_dataset, "--out", run_copy, "--config", "tiny", "--resume",
                         "--steps", "3")
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old)
    assert rc == 1 and "no space left" in one_line(err)
    assert {p.name: p.read_bytes() for p in (run_copy / "last").iterdir()} == before
    assert not list(run_copy.glob(".last.tmp*"))


def test_a_new_run_on_a_full_disk_leaves_no_run_folder(sample_dataset, tmp_path, capsys):
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, hard))
    try:
        rc, _, err = run_cli(capsys, "train", "--data", sample_dataset, "--out", tmp_path / "run", "--config", "tiny",
                         "--steps", "2")
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old)
    assert rc == 1 and "no space left" in one_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
