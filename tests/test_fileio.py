"""kinetween.fileio and kinetween.folderio: atomic file and folder writes, their modes, and what a failure leaves
behind."""

import os

import pytest

from conftest import file_mode
from kinetween.fileio import atomic_open, atomic_path, display_path, write_bytes_atomic, write_text_atomic
from kinetween.folderio import write_dir_atomic




def test_write_text_and_bytes_replace_the_file(tmp_path):
    path = tmp_path / "sub" / "a.txt"
    write_text_atomic(path, "one")
    write_text_atomic(path, "two ü")
    assert path.read_text(encoding="utf-8") == "two ü"
    write_bytes_atomic(path, b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.txt"]


@pytest.mark.parametrize("how", ["path", "open"])
def test_a_failure_mid_write_leaves_the_original_and_no_temp_file(tmp_path, how):
    path = tmp_path / "a.json"
    path.write_text("original")
    with pytest.raises(RuntimeError, match="disk on fire"):
        if how == "path":
            with atomic_path(path) as tmp:
                tmp.write_text("half")
                raise RuntimeError("disk on fire")
        else:
            with atomic_open(path) as f:
                f.write("half")
                raise RuntimeError("disk on fire")
    assert path.read_text() == "original"
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_the_temp_path_keeps_the_suffix_writers_go_by(tmp_path):
    with atomic_path(tmp_path / "clip.GIF", suffix=".gif") as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".gif") and tmp.name.startswith(".")
        tmp.write_bytes(b"GIF89a")
    assert (tmp_path / "clip.GIF").read_bytes() == b"GIF89a"


@pytest.mark.parametrize("before", [None, 0o600, 0o644, 0o755])
def test_new_file_follows_the_umask_and_an_overwritten_one_keeps_its_mode(tmp_path, umask022, before):
    path = tmp_path / "out.bvh"
    if before is not None:
        path.write_text("old")
        os.chmod(path, before)
    write_text_atomic(path, "new")
    assert file_mode(path) == (0o644 if before is None else before)
    os.umask(0o077)
    write_text_atomic(path, "newer")
    assert file_mode(path) == (0o644 if before is None else before) and path.read_text() == "newer"
    write_text_atomic(tmp_path / "fresh.bvh", "x")
    assert file_mode(tmp_path / "fresh.bvh") == 0o600


def test_folder_mode_follows_the_umask(tmp_path, umask022):
    write_dir_atomic(tmp_path / "ckpt", {"a.json": lambda p: p.write_text("{}")})
    assert file_mode(tmp_path / "ckpt") == 0o755
    assert file_mode(tmp_path / "ckpt" / "a.json") == 0o644


def test_folder_swap_replaces_the_contents(tmp_path):
    path = tmp_path / "ckpt"
    write_dir_atomic(path, {"old.txt": lambda p: p.write_text("old"), "both.txt": lambda p: p.write_text("1")})
    write_dir_atomic(path, {"new.txt": lambda p: p.write_text("new"), "both.txt": lambda p: p.write_text("2")})
    assert sorted(p.name for p in path.iterdir()) == ["both.txt", "new.txt"]
    assert (path / "both.txt").read_text() == "2"
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]  # no temp or .old folder left


def test_a_failing_folder_writer_leaves_the_old_folder(tmp_path):
    path = tmp_path / "ckpt"
    write_dir_atomic(path, {"a.txt": lambda p: p.write_text("keep")})

    def boom(p):
        p.write_text("half")
        raise OSError("no space")

    with pytest.raises(OSError, match="no space"):
        write_dir_atomic(path, {"a.txt": lambda p: p.write_text("lost"), "b.bin": boom})
    assert [p.name for p in path.iterdir()] == ["a.txt"] and (path / "a.txt").read_text() == "keep"
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]


def test_display_path_is_relative_inside_the_working_directory(tmp_path, monkeypatch):
    (tmp_path / "datasets" / "d15").mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    assert display_path(tmp_path / "datasets" / "d15") == "datasets/d15"
    assert display_path("datasets/d15") == "datasets/d15"
    monkeypatch.chdir(tmp_path / "datasets" / "d15")
    assert display_path(tmp_path / "datasets") == "datasets"  # outside: the name only, never an absolute path


def test_every_writer_goes_through_the_helper(tmp_path, umask022):
    """BVH, glTF, PNG strip, evaluation and bench JSON: 0644 under umask 022 even over a 0600 file, no temp left."""
    from pathlib import Path

    from kinetween import bench
    from kinetween.data.bvh import load_bvh, save_bvh
    from kinetween.evaluation.report import write_json
    from kinetween.gltf import save_gltf
    from kinetween.render import render_motion

    short = load_bvh(Path(__file__).parent / "fixtures" / "real" / "dataset-2_run_active_001.bvh").slice(0, 3)
    writers = {"a.bvh": lambda p: save_bvh(short, p), "a.glb": lambda p: save_gltf(short, p),
               "a.png": lambda p: render_motion(short, p), "r.json": lambda p: write_json({"x": 1}, p),
               "b.json": lambda p: bench.write_json({"x": 1}, p)}
    for name, write in writers.items():
        path = tmp_path / name
        path.write_text("old")
        os.chmod(path, 0o600)
        write(path)
        assert file_mode(path) == 0o600, name  # a private output stays private
        assert path.read_bytes() != b"old", name
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(writers)


# --- all-or-nothing outputs, folder recovery, output checks (issue 17) -----------------------------------------

def test_staged_files_appear_together_or_not_at_all(tmp_path, umask022):
    from kinetween.errors import KinetweenError
    from kinetween.fileio import StagedFiles

    (tmp_path / "b.bvh").write_text("old")
    with pytest.raises(KinetweenError, match=r"b\.bvh: cannot write file: no space left"):
        with StagedFiles() as staged:
            staged.write(tmp_path / "a.bvh", lambda p: p.write_text("A"))
            staged.write(tmp_path / "b.bvh", lambda p: (_ for _ in ()).throw(OSError(28, "No space left", str(p))))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.bvh"] and (tmp_path / "b.bvh").read_text() == "old"
    with StagedFiles() as staged:
        tmp = staged.path_for(tmp_path / "c.gif")
        assert tmp.suffix == ".gif" and tmp.parent == tmp_path
        tmp.write_text("C")
        staged.write(tmp_path / "b.bvh", lambda p: p.write_text("B"))
        assert not (tmp_path / "c.gif").exists()  # nothing before the end of the block
    assert (tmp_path / "c.gif").read_text() == "C" and (tmp_path / "b.bvh").read_text() == "B"
    assert file_mode(tmp_path / "c.gif") == 0o644 and sorted(p.name for p in tmp_path.iterdir()) == ["b.bvh", "c.gif"]


def test_recover_dir_completes_an_interrupted_swap_and_removes_dead_temp_folders(tmp_path):
    from kinetween.folderio import recover_dir

    (tmp_path / ".ck.old").mkdir()
    (tmp_path / ".ck.old" / "a").write_text("only copy")
    (tmp_path / f".ck.tmp{os.getpid()}-live").mkdir()  # ours: kept
    (tmp_path / ".ck.tmp999999999-dead").mkdir()  # a pid that cannot exist: removed
    (tmp_path / ".ck.tmplegacy").mkdir()  # no pid: removed only under the lock (or when old)
    recover_dir(tmp_path / "ck")
    assert (tmp_path / "ck" / "a").read_text() == "only copy"
    assert sorted(p.name for p in tmp_path.iterdir()) == [f".ck.tmp{os.getpid()}-live", ".ck.tmplegacy", "ck"]
    recover_dir(tmp_path / "ck", locked=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f".ck.tmp{os.getpid()}-live", "ck"]


def test_check_outputs_refuses_an_input_also_through_a_link_and_twice_the_same_output(tmp_path):
    from kinetween.errors import KinetweenError
    from kinetween.fileio import check_outputs

    (tmp_path / "in.bvh").write_text("x")
    os.symlink(tmp_path / "in.bvh", tmp_path / "link.bvh")
    for out in (tmp_path / "in.bvh", tmp_path / "link.bvh", tmp_path / "." / "in.bvh"):
        with pytest.raises(KinetweenError, match="refusing to overwrite"):
            check_outputs([out], [tmp_path / "in.bvh"])
    with pytest.raises(KinetweenError, match="written twice"):
        check_outputs([tmp_path / "o.bvh", tmp_path / "sub" / ".." / "o.bvh"], [])
    check_outputs([tmp_path / "o.bvh", None], [tmp_path / "in.bvh", None])


def test_json_depth_and_regular_files(tmp_path):
    from kinetween.fileio import json_depth_ok, open_regular

    assert json_depth_ok('[{"a": [1, 2]}]') and not json_depth_ok("[" * 65 + "]" * 65)
    assert json_depth_ok('["' + "[" * 1000 + '"]')  # brackets inside a string do not count
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(OSError, match="not a regular file"):
        open_regular(tmp_path / "fifo")  # at once, not waiting for a writer
    with pytest.raises(OSError):
        open_regular(tmp_path)
