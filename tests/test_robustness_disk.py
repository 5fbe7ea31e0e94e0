"""Issue 17, cases 9 and 10, a full disk and file modes: a write that runs out of space (render, convert,
inbetween, prepare) is one line and leaves nothing, multi-file outputs are all or nothing; outputs and prepared
dataset files follow the umask, and an overwritten output keeps its mode."""

from __future__ import annotations

import errno
import os
import resource
import shutil
import signal
from contextlib import contextmanager

import pytest

from conftest import file_mode, run_cli
from robustness_helpers import FAST, REAL, assert_clean
from robustness_helpers import work_fixture  # noqa: F401 (the fixture `work`)


# --- 9. a full disk ----------------------------------------------------------------------------------------

@contextmanager
def file_size_limit(nbytes: int):
    """Writes past ``nbytes`` in any file fail with EFBIG, as a full disk fails them with ENOSPC (the CLI reports
    both as 'no space left')."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old)


@pytest.mark.parametrize("argv", [
    ["render", "{clip}", "--out", "{tmp}/o.gif"],
    ["render", "{clip}", "--out", "{tmp}/o.png"],
    ["render", "{clip}", "--out", "{tmp}/o.mp4"],
    ["convert", "{clip}", "{tmp}/o.bvh"],
    ["convert", "{clip}", "{tmp}/o.glb"],
    ["inbetween", "--clip", "{clip}", "--keyframes", "0,30", "--out", "{tmp}/o.bvh", "--gif", *FAST],
    ["inbetween", "--clip", "{clip}", "--keyframes", "0,30", "--out", "{tmp}/o.bvh", "--samples", "3", "--gif", *FAST],
], ids=["render-gif", "render-png", "render-mp4", "convert-bvh", "convert-glb", "inbetween-gif",
        "inbetween-samples-gif"])
def test_a_full_disk_is_one_line_and_leaves_nothing(work, capsys, argv):
    tmp, clip = work
    argv = [a.format(clip=clip, tmp=tmp) for a in argv]
    with file_size_limit(24_000):  # the BVH of 31 frames fits, a GIF or a whole clip does not
        rc, out, err = run_cli(capsys, *argv)
    # (ffmpeg, a process of its own, only fails to finish the MP4: there the message says so)
    assert_clean(rc, err, "cannot write file" if argv[-1].endswith(".mp4") else "no space left")
    assert out == "" and sorted(p.name for p in tmp.iterdir()) == ["in.bvh"]


def test_multi_file_outputs_are_all_or_nothing(work, capsys, monkeypatch):
    """The third of three samples fails to write (ENOSPC): OUT_0 and OUT_1 are not left behind."""
    import kinetween.api as api

    tmp, clip = work
    real, calls = api.save_motion, []

    def flaky(motion, path):
        calls.append(path)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(motion, path)

    monkeypatch.setattr(api, "save_motion", flaky)
    rc, out, err = run_cli(capsys, "inbetween", "--clip", clip, "--keyframes", "0,30", "--out", tmp / "o.bvh",
                       "--samples", "3", *FAST)
    assert_clean(rc, err, "no space left", str(tmp / "o_2.bvh"))
    assert len(calls) == 3 and sorted(p.name for p in tmp.iterdir()) == ["in.bvh"]


def test_prepare_on_a_full_disk_is_one_line_and_leaves_nothing(tmp_path, capsys):
    src = tmp_path / "clips"
    src.mkdir()
    for p in sorted(REAL.glob("*.bvh"))[:3]:
        shutil.copy(p, src / p.name)
    with file_size_limit(200_000):
        rc, _, err = run_cli(capsys, "prepare", src, "--out", tmp_path / "ds", "--workers", "1")
    assert_clean(rc, err, "no space left", str(tmp_path / "ds"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clips"]


# --- 10. file modes ----------------------------------------------------------------------------------------



def test_outputs_follow_the_umask_and_an_overwritten_one_keeps_its_mode(work, capsys, umask022):
    tmp, clip = work
    for name in ("o.bvh", "o.glb", "o.gltf"):
        (tmp / name).write_text("old")
        os.chmod(tmp / name, 0o600 if name != "o.glb" else 0o644)
        assert run_cli(capsys, "convert", clip, tmp / name)[0] == 0
        assert file_mode(tmp / name) == (0o600 if name != "o.glb" else 0o644), name
    (tmp / "s_1.gif").write_text("old")
    os.chmod(tmp / "s_1.gif", 0o600)
    assert run_cli(capsys, "inbetween", "--clip", clip, "--keyframes", "0,20", "--out", tmp / "s.bvh", "--samples", "2",
               "--gif", *FAST)[0] == 0
    for name in ("s_0.bvh", "s_1.bvh", "s_0.gif"):
        assert file_mode(tmp / name) == 0o644, name
    assert file_mode(tmp / "s_1.gif") == 0o600
    os.umask(0o077)
    assert run_cli(capsys, "convert", clip, tmp / "new.bvh")[0] == 0
    assert file_mode(tmp / "new.bvh") == 0o600


def test_prepared_dataset_files_follow_the_umask(tmp_path, umask022):
    from kinetween.data.prepare import prepare

    prepare([sorted(REAL.glob("*.bvh"))[0], sorted(REAL.glob("*.bvh"))[1]], tmp_path / "ds", workers=1, progress=False,
            window=20)
    assert file_mode(tmp_path / "ds") == 0o755
    assert file_mode(tmp_path / "ds" / "arrays.npz") == 0o644 and file_mode(tmp_path / "ds" / "meta.json") == 0o644
