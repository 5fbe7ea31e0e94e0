"""Clips from zip archives and several sources (``data.sources``), and splits that do not move when clips are added
(``data.splits``)."""

import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from kinetween.data.bvh import load_bvh
from kinetween.data.dataset import load_dataset
from kinetween.data.prepare import prepare
from kinetween.data.sources import find_clips, open_clip
from kinetween.data.splits import SPLIT_PINS, SPLITS, clip_key, hash_unit, pinned_splits, split_clips, split_of_key
from kinetween.errors import BVHError, DatasetError

REAL = Path(__file__).parent / "fixtures" / "real"
CLIPS = sorted(REAL.glob("*.bvh"))
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "bandai_namco"


# --------------------------------------------------------------------------------------- splits

def test_pinned_splits_are_todays_split():
    pins = pinned_splits()
    counts = {s: sum(1 for v in pins.values() if v == i) for i, s in enumerate(SPLITS)}
    assert counts == {"train": 619, "val": 77, "test": 77}  # the 773 clips as prepared before splits were stable
    assert split_of_key("dataset-1_dance-short_normal_001") == 2  # the test split's dance stays in test
    for path in CLIPS:
        assert split_of_key(clip_key(path.name)) == 0


@pytest.mark.skipif(not SHARED.is_dir(), reason="needs ../shared/data")
def test_pins_cover_every_shared_clip():
    stems = {p.stem for p in SHARED.rglob("*.bvh")}
    assert stems == set(pinned_splits())


def test_hash_split_is_a_function_of_the_name_and_stable_under_additions():
    keys = [f"dataset-9_walk_style{i}_{i:03d}" for i in range(400)]
    more = [f"other_rig_take_{i:03d}" for i in range(300)]
    before = split_clips(keys)
    after = split_clips(more[:150] + keys + more[150:])
    assert np.array_equal(after[150:550], before)  # nobody moved when clips were added around them
    assert np.array_equal(split_clips(keys[::-1])[::-1], before)  # nor when the order changed
    share = np.bincount(before, minlength=3) / len(keys)
    assert share[0] == pytest.approx(0.8, abs=0.06) and share[1] == pytest.approx(0.1, abs=0.04)
    assert hash_unit("a") == hash_unit("a") != hash_unit("b") and 0 <= hash_unit("x") < 1
    assert clip_key("x/y/dataset-1_bow_sad_001.bvh") == clip_key("a.zip::dataset-1_bow_sad_001.bvh")


def test_tiny_datasets_still_get_every_split_and_tiny_ones_only():
    keys = [clip_key(p.name) for p in CLIPS]  # all five are pinned to train
    split = split_clips(keys)
    assert sorted(np.bincount(split, minlength=3)) == [1, 1, 3]
    assert split_clips(keys[:2]).tolist() == [0, 0]
    many = [f"k{i}" for i in range(50)] + keys
    assert split_clips(many)[-5:].tolist() == [0] * 5  # at this size the pins hold


def test_pins_file_is_versioned():
    doc = json.loads(SPLIT_PINS.read_text())
    assert doc["format"] == "kinetween-split-pins" and doc["format_version"] == 1


# --------------------------------------------------------------------------------------- archives

@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """The sample clips in a folder and in a zip (the same order), plus a broken member and a file that is no clip."""
    root = tmp_path_factory.mktemp("arch")
    folder = root / "clips"
    folder.mkdir()
    for p in CLIPS:
        shutil.copy(p, folder / p.name)
    zpath = root / "more.zip"
    with zipfile.ZipFile(zpath, "w", zipfile.ZIP_DEFLATED) as z:
        for p in CLIPS:
            z.write(p, "data/" + p.name)
        z.writestr("data/broken.bvh", "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n}\n")
        z.writestr("data/readme.txt", "not a clip")
    return folder, zpath


def test_archive_members_read_like_files(archive):
    folder, zpath = archive
    roots, found = find_clips([zpath])
    assert roots == [str(zpath)]
    assert [f.rel for f in found] == ["data/broken.bvh", *("data/" + p.name for p in CLIPS)]
    member = next(f for f in found if f.rel.endswith(CLIPS[2].name))
    a, b = open_clip(member.path), load_bvh(CLIPS[2])
    assert np.array_equal(a.local_rotations, b.local_rotations) and np.array_equal(a.local_positions, b.local_positions)
    with pytest.raises(BVHError, match=r"more\.zip::data/broken\.bvh"):
        open_clip(next(f.path for f in found if f.rel == "data/broken.bvh"))
    with pytest.raises(BVHError, match="no such member"):
        open_clip(f"{zpath}::data/missing.bvh")


def test_prepare_from_an_archive_equals_prepare_from_the_folder(archive, tmp_path):
    folder, zpath = archive
    with pytest.warns(UserWarning, match="broken.bvh"):
        s_zip = prepare([zpath], tmp_path / "z", workers=1, progress=False)
    s_dir = prepare([folder], tmp_path / "d", workers=1, progress=False)
    assert s_zip.data_hash == s_dir.data_hash and s_zip.unreadable and not s_dir.unreadable
    meta = load_dataset(tmp_path / "z").meta
    assert meta["roots"] == [str(zpath)] and meta["split_rule"].startswith("pinned")
    assert all(c["path"].startswith("data/") for c in meta["clips"])


def test_prepare_takes_several_sources_and_adding_one_moves_no_clip(archive, tmp_path):
    folder, zpath = archive
    extra = tmp_path / "extra"
    extra.mkdir()
    m = load_bvh(CLIPS[0])
    from kinetween.data.bvh import save_bvh
    for i in range(12):  # other takes: enough clips that the tiny-dataset rule stays off
        save_bvh(m.slice(i * 5, i * 5 + 100), extra / f"take_{i:02d}.bvh")
    one = prepare([extra], tmp_path / "one", workers=1, progress=False)
    both = prepare([extra, folder], tmp_path / "both", workers=1, progress=False)
    assert sum(one.clips.values()) == 12 and sum(both.clips.values()) == 17
    split_one = {c["path"]: c["split"] for c in load_dataset(tmp_path / "one").meta["clips"]}
    split_both = {c["path"]: c["split"] for c in load_dataset(tmp_path / "both").meta["clips"] if c["root"] == 0}
    assert split_one == split_both


def test_a_missing_source_and_a_bad_archive_are_named(tmp_path):
    with pytest.raises(DatasetError, match="nowhere.zip: no such file"):
        prepare([tmp_path / "nowhere.zip"], tmp_path / "out", progress=False)
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(DatasetError, match="bad.zip: not a readable zip archive"):
        prepare([bad], tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
