"""Issue 17, case 6 for checkpoints: corruption is detected. SHA256SUMS is written by save_checkpoint for every
file and verified where each file is read (the shipped model must be verifiable; an old checkpoint without it
loads and samples the same); config.json is checked against its schema with or without checksums; corrupt
weights and a corrupt resume state are one line with nothing changed. Crash windows (7) are in
test_robustness_crash.py, the run-folder lock (8), modes (10) and a full disk in test_robustness_run_folder.py."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from conftest import run_cli
from kinetween.errors import CheckpointError
from checkpoint_helpers import SHIPPED, WALK, edit_json, flip_byte, one_line
from checkpoint_helpers import model_copy_fixture, run_copy_fixture, tiny_run_fixture  # noqa: F401 (fixtures)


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
