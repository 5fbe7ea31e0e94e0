"""Issue 17, cases 6-8 and 10 for checkpoints: corruption is detected (SHA256SUMS written by save_checkpoint and
verified where each file is read, config.json checked against its schema), a kill in the checkpoint swap loses
nothing, the run folder is locked, files and folders follow the umask."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import file_mode, run_cli, tiny_config
from kinetween.assets import SHIPPED_MODEL
from kinetween.errors import CheckpointError, KinetweenError

SHIPPED = SHIPPED_MODEL
WALK = Path(__file__).parent / "fixtures" / "real" / "dataset-1_walk_happy_002.bvh"




def one_line(err: str) -> str:
    lines = [ln for ln in err.strip().replace("\r", "\n").splitlines() if ln and "%|" not in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, sample_dataset):
    """A 2-step tiny run (last/ resumable, best/), trained once for the module; tests copy it."""
    from kinetween.training.loop import train

    out = tmp_path_factory.mktemp("robust") / "run"
    train(tiny_config(2), sample_dataset, out, progress=False)
    return out


@pytest.fixture
def run_copy(tiny_run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(tiny_run, dst)
    return dst


@pytest.fixture
def model_copy(tmp_path):
    dst = tmp_path / "model"
    shutil.copytree(SHIPPED, dst)
    return dst


def flip_byte(path: Path, offset: int | None = None) -> None:
    data = bytearray(path.read_bytes())
    i = len(data) // 2 if offset is None else offset
    data[i] ^= 0x01
    path.write_bytes(bytes(data))


def edit_json(path: Path, fn) -> None:
    meta = json.loads(path.read_text())
    meta = fn(meta) or meta
    path.write_text(json.dumps(meta))


# --- 6. checksums ------------------------------------------------------------------------------------------

def test_save_checkpoint_writes_sha256sums_of_every_file(tiny_run):
    import hashlib

    for name in ("last", "best"):
        folder = tiny_run / name
        sums = dict(reversed(line.split("  ")) for line in (folder / "SHA256SUMS").read_text().splitlines())
        files = sorted(p.name for p in folder.iterdir() if p.name != "SHA256SUMS")
        assert sorted(sums) == files
        for n, h in sums.items():
            assert hashlib.sha256((folder / n).read_bytes()).hexdigest() == h
    assert {"train_state.safetensors", "state.json"} <= set((tiny_run / "last" / "SHA256SUMS").read_text().split())


@pytest.mark.parametrize("name", ["model.safetensors", "config.json"])
def test_a_flipped_byte_is_a_checksum_error(run_copy, name):
    from kinetween.api import load_model

    flip_byte(run_copy / "best" / name)
    with pytest.raises(CheckpointError, match=rf"{name}: checksum mismatch"):
        load_model(run_copy / "best")


def test_the_shipped_model_is_verified_against_its_sha256sums(model_copy, monkeypatch):
    import kinetween.api as api

    monkeypatch.setattr(api, "SHIPPED_MODEL", model_copy)
    api.load_model()  # intact: loads
    flip_byte(model_copy / "model.safetensors", 1000)
    with pytest.raises(CheckpointError, match="model.safetensors: checksum mismatch"):
        api.load_model()
    shutil.copy(SHIPPED / "model.safetensors", model_copy / "model.safetensors")
    (model_copy / "SHA256SUMS").unlink()
    with pytest.raises(CheckpointError, match="no SHA256SUMS"):
        api.load_model()  # the shipped model must be verifiable
    api.load_model(model_copy)  # a checkpoint folder from before checksums still loads


def test_an_old_checkpoint_without_checksums_loads_and_samples_the_same(run_copy):
    from kinetween.api import inbetween_clip, load_model
    from kinetween.sampling.inbetween import SampleConfig

    cfg = SampleConfig(num_inference_steps=2)
    a = inbetween_clip(load_model(run_copy / "best"), WALK, [0, 1, 20], config=cfg)[0]
    (run_copy / "best" / "SHA256SUMS").unlink()
    b = inbetween_clip(load_model(run_copy / "best"), WALK, [0, 1, 20], config=cfg)[0]
    np.testing.assert_array_equal(a.local_rotations, b.local_rotations)


def _xporition(meta):
    meta["data"]["skeleton"]["channels"][0][0] = "Xporition"


def _normaliser_digit(meta):
    meta["data"]["normalizer"]["std"][3] *= 1.1


CORRUPT_CONFIG = {
    "Xposition->Xporition": _xporition,
    "data.fps -1": lambda m: m["data"].update(fps=-1),
    "data.fps string": lambda m: m["data"].update(fps="15"),
    "data.fps 1e300": lambda m: m["data"].update(fps=1e300),
    "data.window 0": lambda m: m["data"].update(window=0),
    "data.window 1e9": lambda m: m["data"].update(window=10**9),
    "data.window float": lambda m: m["data"].update(window=75.5),
    "top-level list": lambda m: [m],
    "missing data.layout": lambda m: m["data"].pop("layout") and None,
    "missing config": lambda m: m.pop("config") and None,
    "std 0": lambda m: m["data"]["normalizer"]["std"].__setitem__(0, 0.0),
    "mean short": lambda m: m["data"]["normalizer"]["mean"].pop() and None,
    "parent after child": lambda m: m["data"]["skeleton"]["parents"].__setitem__(1, 5),
    "d_model 1e6": lambda m: m["config"]["model"].update(d_model=1_000_000, num_heads=1),
    "num_steps 1e9": lambda m: m["config"]["diffusion"].update(num_steps=10**9),
    "d_model string": lambda m: m["config"]["model"].update(d_model="128"),
    "unknown model key": lambda m: m["config"]["model"].update(bogus=1),
    "train.lr nan": lambda m: m["config"]["train"].update(lr=float("nan")),
    "format_version 2": lambda m: m.update(format_version=2),
    "feature_joints out of range": lambda m: m["data"]["layout"]["feature_joints"].__setitem__(1, 999),
}


@pytest.mark.parametrize("case", sorted(CORRUPT_CONFIG))
def test_a_bad_config_is_a_checkpoint_error_with_or_without_checksums(run_copy, case):
    from kinetween.api import load_model

    folder = run_copy / "best"
    edit_json(folder / "config.json", CORRUPT_CONFIG[case])
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_model(folder)
    (folder / "SHA256SUMS").unlink()  # a checkpoint from before checksums: the schema catches it
    with pytest.raises(CheckpointError, match=r"config\.json|do not match the config"):
        load_model(folder)


def test_a_changed_normaliser_digit_is_caught_by_the_checksum(run_copy):
    from kinetween.api import load_model

    edit_json(run_copy / "best" / "config.json", _normaliser_digit)
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_model(run_copy / "best")


@pytest.mark.parametrize("how", ["header length", "header json", "truncated", "empty", "wrong shapes"])
def test_corrupt_weights_are_a_checkpoint_error(run_copy, how):
    from kinetween.api import load_model
    from safetensors.torch import load_file, save_file

    f = run_copy / "best" / "model.safetensors"
    data = bytearray(f.read_bytes())
    if how == "header length":
        data[:8] = (2**62).to_bytes(8, "little")
    elif how == "header json":
        data[10:20] = b"}}}}}}}}}}"
    elif how == "truncated":
        data = data[: len(data) // 2]
    elif how == "empty":
        data = bytearray()
    else:
        state = load_file(str(f))
        k = sorted(state)[0]
        state[k] = state[k].reshape(-1)[:3].clone()
        save_file(state, str(f))
        data = bytearray(f.read_bytes())
    f.write_bytes(bytes(data))
    (run_copy / "best" / "SHA256SUMS").unlink()
    with pytest.raises(CheckpointError, match="model.safetensors"):
        load_model(run_copy / "best")


@pytest.mark.parametrize("how", ["state.json bad utf-8", "state.json missing key", "state.json step string",
                                 "train_state flipped", "train_state header", "np_rng wrong", "np_rng huge",
                                 "config d_model 1e6"])
def test_resume_from_a_corrupt_checkpoint_is_one_line(run_copy, sample_dataset, capsys, how):
    last = run_copy / "last"
    if how == "state.json bad utf-8":
        (last / "state.json").write_bytes(b'{"info": "\xff\xfe"}')
    elif how == "state.json missing key":
        edit_json(last / "state.json", lambda s: s.pop("param_groups") and None)
    elif how == "state.json step string":
        edit_json(last / "state.json", lambda s: s["info"].update(step="2"))
    elif how == "np_rng wrong":
        edit_json(last / "state.json", lambda s: s.update(np_rng={"bit_generator": "PCG64", "state": 1}))
    elif how == "np_rng huge":
        edit_json(last / "state.json", lambda s: s["np_rng"]["state"].update(state=10**60))
    elif how == "config d_model 1e6":  # the model is built before its weights are read: no 4 TB allocation
        edit_json(last / "config.json", lambda m: m["config"]["model"].update(d_model=10**6, num_heads=1))
    elif how == "train_state flipped":
        flip_byte(last / "train_state.safetensors")
    else:
        data = bytearray((last / "train_state.safetensors").read_bytes())
        data[:8] = (10**12).to_bytes(8, "little")
        (last / "train_state.safetensors").write_bytes(bytes(data))
    # A flipped bit inside the tensor data can only be seen by the checksum; the rest by the schema too.
    for sums in ((True,) if how == "train_state flipped" else (True, False)):
        if not sums:
            (last / "SHA256SUMS").unlink()
        before = {p.name: p.read_bytes() for p in last.iterdir()}
        rc, _, err = run_cli(capsys, "train", "--data", sample_dataset, "--out", run_copy, "--config", "tiny", "--resume",
                         "--steps", "3")
        assert rc == 1 and str(last) in one_line(err), err
        assert {p.name: p.read_bytes() for p in last.iterdir()} == before  # nothing changed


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
