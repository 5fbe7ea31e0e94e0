"""Shared fixtures: the real sample clips, a dataset prepared from them, and a tiny model trained in the run."""

from __future__ import annotations

import dataclasses
import os
import stat
from pathlib import Path

import pytest

# One torch thread per test process (set before anything imports torch; an explicit OMP_NUM_THREADS wins): the
# suite's models are small, and on a shared 2-core machine a second intra-op thread waits on a busy core far more
# than it helps. Subprocesses the tests start (the CLI, servers, torchrun) inherit it.
os.environ.setdefault("OMP_NUM_THREADS", "1")

FIXTURES = Path(__file__).parent / "fixtures"
REAL = FIXTURES / "real"


@pytest.fixture(scope="session")
def real_clips() -> list[Path]:
    return sorted(REAL.glob("*.bvh"))


@pytest.fixture(scope="session")
def model():
    """The shipped model, loaded once for the whole run (files that need another model define their own)."""
    from kinetween.api import load_model

    return load_model()


@pytest.fixture
def client(model):
    """FastAPI's TestClient on a fresh app (fresh clip store) around the shipped model."""
    from fastapi.testclient import TestClient

    from kinetween.server.app import create_app

    with TestClient(create_app(model)) as c:
        yield c


@pytest.fixture(scope="module")
def server_url(model):
    """The editor's server (tests/editor_page.py) around the shipped model, for one browser-test module."""
    from editor_page import start_server

    url, stop = start_server(model)
    yield url
    stop()


@pytest.fixture(scope="module")
def browser():
    """Chromium, launched once for one browser-test module (tests/editor_page.py)."""
    from editor_page import launch_browser

    yield from launch_browser()


@pytest.fixture
def page(browser, server_url):
    """A fresh editor page in a fresh browser context (tests/editor_page.py)."""
    from editor_page import open_page

    yield from open_page(browser, server_url)


@pytest.fixture(scope="session")
def sample_dataset(tmp_path_factory, real_clips) -> Path:
    from kinetween.data.prepare import prepare

    out = tmp_path_factory.mktemp("dataset") / "samples15"
    prepare([REAL], out, workers=1, progress=False)
    return out


def tiny_config(steps: int = 150, **train):
    from kinetween.config import get_preset

    cfg = get_preset("tiny")
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=steps, **train))


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory, sample_dataset) -> Path:
    """A tiny model trained for a few seconds on the sample clips (its best/ checkpoint)."""
    from kinetween.training.loop import train

    out = tmp_path_factory.mktemp("run") / "tiny"
    train(tiny_config(150), sample_dataset, out, progress=False)
    return out / "best"


@pytest.fixture(scope="session")
def tiny_model(tiny_checkpoint):
    from kinetween.api import load_model

    return load_model(tiny_checkpoint)


def run_cli(capsys, *argv):
    """(exit status, stdout, stderr) of the CLI in-process; argparse's SystemExit becomes its status."""
    from kinetween.cli import main

    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def file_mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask022():
    old = os.umask(0o022)
    yield
    os.umask(old)


@pytest.fixture(scope="module")
def one_thread():
    """torch on one thread for a module's tests (its small models are faster so, and the suite shares 2 cores)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
