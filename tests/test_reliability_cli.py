"""The last command-line tracebacks of issue 30, each a one-line error naming the input with nothing written, and
training runs that a kill at any instant leaves resumable."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

from conftest import run_cli, tiny_config
from kinetween.data.bvh import bvh_text, load_bvh

CLIPS = Path(__file__).resolve().parents[1] / "src" / "kinetween" / "assets" / "clips"
WALK, RUN = CLIPS / "dataset-1_walk_happy_002.bvh", CLIPS / "dataset-2_run_active_001.bvh"


def one_line(err: str) -> str:
    lines = [ln for ln in err.strip().replace("\r", "\n").splitlines() if ln and "%|" not in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def refused(capsys, *argv) -> str:
    rc, _, err = run_cli(capsys, *argv)
    assert rc == 1, err
    line = one_line(err)
    assert line.startswith("kinetween: error: "), line
    return line


def edited(tmp_path, name, fn) -> Path:
    text = WALK.read_text()
    head, _, body = text.partition("MOTION\n")
    lines = body.splitlines()
    out = tmp_path / name
    out.write_text(fn(head, lines))
    return out


def test_render_gif_of_a_slow_clip(tmp_path, capsys):
    slow = edited(tmp_path, "slow.bvh", lambda h, ls: h + "MOTION\n" + ls[0] + "\nFrame Time: 700\n"
                  + "\n".join(ls[2:]) + "\n")
    line = refused(capsys, "render", slow, "--out", tmp_path / "x.gif")
    assert "x.gif" in line and "655.35 s" in line and not (tmp_path / "x.gif").exists()
    assert run_cli(capsys, "render", slow, "--out", tmp_path / "x.gif", "--fps", "0.002")[0] == 0  # 500 s a frame


def test_convert_fps_of_a_huge_position_names_the_input(tmp_path, capsys):
    def huge(head, lines):
        row = lines[5].split()
        row[0] = "1e308"
        lines[5] = " ".join(row)
        return head + "MOTION\n" + "\n".join(lines) + "\n"

    src = edited(tmp_path, "huge.bvh", huge)
    for fps in ("60", "45", "10"):
        line = refused(capsys, "convert", src, tmp_path / "o.bvh", "--fps", fps)
        assert f"{src}: frame 3: joint 'joint_Root' has a translation of 1e+308" in line
        assert not (tmp_path / "o.bvh").exists()


def test_inbetween_without_keyframes_or_at(tmp_path, capsys):
    assert "--clip needs --keyframes" in refused(capsys, "inbetween", "--clip", WALK, "--out", tmp_path / "x.bvh")
    assert "--at" in refused(capsys, "inbetween", "--poses", WALK, "--out", tmp_path / "x.bvh")
    assert not list(tmp_path.iterdir())


def test_stitch_gif_failing_leaves_no_motion_file(tmp_path, capsys):
    line = refused(capsys, "stitch", WALK, RUN, "--transition", "10", "--out", tmp_path / "s.bvh", "--gif",
                   "--fps", "0.001", "--method", "interpolation")
    assert "s.gif" in line and not list(tmp_path.iterdir())
    assert run_cli(capsys, "stitch", WALK, RUN, "--transition", "10", "--out", tmp_path / "s.bvh", "--gif",
                   "--method", "interpolation")[0] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.bvh", "s.gif"]


def test_train_refuses_a_model_too_large_before_allocating(sample_dataset, tmp_path, capsys):
    line = refused(capsys, "train", "--data", sample_dataset, "--out", tmp_path / "run", "--config", "tiny",
                   "--set", "model.d_model=100000", "--steps", "2")
    assert "model.d_model=100000" in line and "parameters" in line
    assert not (tmp_path / "run").exists()


def test_resume_with_a_binary_log_names_it(sample_dataset, tmp_path, capsys):
    from kinetween.training.loop import train

    out = tmp_path / "run"
    train(tiny_config(2), sample_dataset, out, progress=False)
    (out / "log.csv").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00binary")
    before = {p.name: p.read_bytes() for p in (out / "last").iterdir()}
    line = refused(capsys, "train", "--data", sample_dataset, "--out", out, "--config", "tiny", "--resume",
                   "--steps", "4")
    assert str(out / "log.csv") in line and "move it away" in line
    assert {p.name: p.read_bytes() for p in (out / "last").iterdir()} == before


STOPS = [("best", "before"), ("best", "after"), ("last", "after")]
# One process imports the training once, then forks a child for each stop: the child trains the tiny config and is
# killed (os._exit: no finally block runs) right before or after it saves that checkpoint folder the first time.
KILLED_RUNS = """
import dataclasses, json, os, sys
from pathlib import Path
import kinetween.training.loop as loop
from kinetween.config import get_preset
data, runs = sys.argv[1], json.loads(sys.argv[2])
cfg = get_preset("tiny")
cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=6, eval_every=2, log_every=1))
real = loop.save_checkpoint
codes = []
for out, stop_name, when in runs:
    pid = os.fork()
    if pid == 0:
        def save(path, **kw):
            if Path(path).name == stop_name and when == "before":
                os._exit(9)
            real(path, **kw)
            if Path(path).name == stop_name and when == "after":
                os._exit(9)

        loop.save_checkpoint = save
        try:
            loop.train(cfg, data, out, progress=False)
        finally:
            os._exit(1)  # not killed where it should have been
    codes.append(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]))
print(json.dumps(codes))
"""


@pytest.fixture(scope="module")
def killed_runs(sample_dataset, tmp_path_factory):
    """{stop: run folder} of the tiny training killed at each of STOPS (the exit status of each checked)."""
    import json
    import subprocess
    import sys

    base = tmp_path_factory.mktemp("killed")
    runs = [(str(base / f"{name}-{when}"), name, when) for name, when in STOPS]
    src = Path(__file__).resolve().parents[1] / "src"
    env = {**os.environ, "PYTHONPATH": str(src), "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", KILLED_RUNS, str(sample_dataset), json.dumps(runs)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.splitlines()[-1]) == [9] * len(STOPS), done.stderr
    return {stop: Path(run[0]) for stop, run in zip(STOPS, runs)}


@pytest.mark.parametrize("stop", STOPS)
def test_a_kill_around_the_first_checkpoints_leaves_a_run_that_resumes(killed_runs, sample_dataset, capsys, stop):
    """Killed right before or after the first best/ (or the first last/): last/ is there and --resume goes on."""
    out = killed_runs[stop]
    assert (out / "last" / "config.json").is_file()  # last/ is saved before the first best/
    rc, printed, err = run_cli(capsys, "train", "--data", sample_dataset, "--out", out, "--config", "tiny",
                               "--resume", "--steps", "6")
    assert rc == 0, err
    assert re.search(r"done: step 6, best validation loss \d", printed), printed
    assert (out / "best" / "config.json").is_file()


def test_resumed_best_is_best_dirs_own(tmp_path, sample_dataset):
    from kinetween.training.guards import resumed_best
    from kinetween.training.loop import train

    out = tmp_path / "run"
    result = train(tiny_config(2, eval_every=2), sample_dataset, out, progress=False)
    assert resumed_best(out, 123.0) == pytest.approx(result.best_val)
    shutil.rmtree(out / "best")
    assert resumed_best(out, 123.0) == float("inf")


def test_model_size_counted_without_allocating():
    import dataclasses

    from kinetween.config import get_preset
    from kinetween.errors import ConfigError
    from kinetween.training.guards import check_model_size, count_parameters

    tiny = dataclasses.replace(get_preset("tiny").model, feature_dim=200)
    n = count_parameters(tiny)
    from kinetween.model.denoiser import Denoiser

    assert n == sum(p.numel() for p in Denoiser(tiny).parameters())
    with pytest.raises(ConfigError, match="model.d_model=100000"):
        check_model_size(dataclasses.replace(tiny, d_model=100000, ff_dim=4 * 100000))


def test_bvh_pieces_are_the_text():
    from kinetween.data.bvh import iter_bvh

    m = load_bvh(WALK)
    assert "".join(iter_bvh(m)) == bvh_text(m)


# --- paths and partial keys ----------------------------------------------------------------------------------

def test_borrowed_path_is_anchored_at_the_character(model):
    """--path-from of a clip 500 units away: the root follows its shape from where the character is, without the
    issue's 505 cm jump in one frame."""
    import numpy as np

    from kinetween.api import inbetween_clip, path_from_clip
    from kinetween.data.kinematics import global_positions

    walk, run = load_bvh(WALK), load_bvh(RUN)
    traj = model.layout.trajectory_joint
    pos = run.local_positions.copy()
    pos[:, traj, 0] += 500.0
    far = run.with_frames(run.local_rotations, pos)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # no "key pose far from the path" now
        warnings.filterwarnings("ignore", message=".*bone offsets.*")
        out = inbetween_clip(model, walk, list(range(10)), length=40, path_from=far, method="interpolation")[0]
    root = global_positions(out)[:, traj][:, [0, 2]]
    assert np.linalg.norm(np.diff(root, axis=0), axis=1).max() < 30.0
    path = path_from_clip(model, far, length=40)
    start = global_positions(walk.resample(model.fps))[9, traj][[0, 2]]
    expected = path.xz - path.xz[9] + start  # the path's shape, from the root of the key pose it takes over from
    n = len(expected)  # the run is shorter than the output: its path ends there
    assert n > 20 and np.abs(root[10:n] - expected[10:n]).max() < 1e-3


def test_a_path_starting_far_from_the_key_pose_warns_once(model):
    from kinetween.api import inbetween_clip
    from kinetween.data.kinematics import global_positions

    walk = load_bvh(WALK)
    traj = model.layout.trajectory_joint
    x, _, z = global_positions(walk.resample(model.fps))[9, traj]
    rows = [[f, float(x) + 366.0, float(z) + 2.0 * (f - 9)] for f in range(10, 30)]
    with pytest.warns(UserWarning, match=r"path: it starts 366 units from the key pose at frame 9") as caught:
        inbetween_clip(model, walk, list(range(10)), length=30, path=rows, method="interpolation")
    assert len([w for w in caught if "it starts" in str(w.message)]) == 1
    near = [[f, float(x), float(z) + 2.0 * (f - 9)] for f in range(10, 30)]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        warnings.filterwarnings("ignore", message=".*bone offsets.*")
        inbetween_clip(model, walk, list(range(10)), length=30, path=near, method="interpolation")


def test_readme_partial_key_at_a_frame_not_in_keyframes(tmp_path, capsys):
    rc, out, err = run_cli(capsys, "inbetween", "--clip", WALK, "--keyframes", "0-9,40", "--joints",
                           "25:legs,root;40:arms", "--out", tmp_path / "o.bvh", "--method", "interpolation")
    assert rc == 0, err
    assert load_bvh(tmp_path / "o.bvh").num_frames == 41


def test_a_full_disk_in_training_names_the_file(sample_dataset, tmp_path, capsys):
    import resource
    import signal

    from kinetween.training.loop import train

    out = tmp_path / "run"
    train(tiny_config(2), sample_dataset, out, progress=False)
    limit = (out / "log.csv").stat().st_size + 10  # the next log row, the plot and the checkpoints do not fit
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        line = refused(capsys, "train", "--data", sample_dataset, "--out", out, "--config", "tiny", "--resume",
                       "--steps", "4")
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old)
    assert "no space left" in line and str(out) in line, line
