"""What the checkpoint robustness tests of issue 17 share (test_robustness_checkpoint.py, test_robustness_crash.py,
test_robustness_run_folder.py): the shipped model and the sample walk, the one line of a CLI failure, a 2-step tiny
run trained once per test module (``tiny_run``) and fresh copies of it and of the shipped model (``run_copy``,
``model_copy``), a flipped byte and an edited JSON file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from conftest import tiny_config
from kinetween.assets import SHIPPED_MODEL

SHIPPED = SHIPPED_MODEL
WALK = Path(__file__).parent / "fixtures" / "real" / "dataset-1_walk_happy_002.bvh"


def one_line(err: str) -> str:
    lines = [ln for ln in err.strip().replace("\r", "\n").splitlines() if ln and "%|" not in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module", name="tiny_run")
def tiny_run_fixture(tmp_path_factory, sample_dataset):
    """A 2-step tiny run (last/ resumable, best/), trained once for the module; tests copy it."""
    from kinetween.training.loop import train

    out = tmp_path_factory.mktemp("robust") / "run"
    train(tiny_config(2), sample_dataset, out, progress=False)
    return out


@pytest.fixture(name="run_copy")
def run_copy_fixture(tiny_run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(tiny_run, dst)
    return dst


@pytest.fixture(name="model_copy")
def model_copy_fixture(tmp_path):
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
