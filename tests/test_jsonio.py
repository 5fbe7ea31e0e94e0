"""The one reader of versioned JSON (jsonio.py) and the Skeleton checks that a checkpoint's validator now relies on."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kinetween.data.skeleton import Skeleton
from kinetween.errors import CheckpointError, DatasetError
from kinetween.jsonio import read_versioned_json


def _write(tmp_path, data) -> object:
    p = tmp_path / "meta.json"
    p.write_bytes(data if isinstance(data, bytes) else json.dumps(data).encode())
    return p


@pytest.mark.parametrize("data,message", [
    ({"format": "kinetween-dataset", "format_version": 3},
     r"meta\.json: format_version 3, this kinetween reads 1; again"),
    ({"format": "kinetween-dataset", "format_version": "1"}, r"format_version '1', this kinetween reads 1"),
    ({"format": "other", "format_version": 1}, r"meta\.json: not a kinetween dataset"),
    ([1, 2], r"meta\.json: expected a JSON object, got list"),
    (b'{"a": "\xff"}', r"meta\.json: corrupt \(not UTF-8 text at byte 7\)"),
    (b"[" * 100 + b"]" * 100, r"meta\.json: corrupt JSON \(nested too deeply\)"),
    (b"{", r"meta\.json: corrupt JSON"),
])
def test_each_fault_is_the_callers_error_naming_the_file(tmp_path, data, message):
    with pytest.raises(DatasetError, match=message):
        read_versioned_json(_write(tmp_path, data), DatasetError, version=1, name="kinetween-dataset", what="dataset",
                            again="; again")


def test_a_good_file_reads_and_a_missing_one_gets_the_hint(tmp_path):
    meta = {"format": "kinetween-dataset", "format_version": 1, "x": [1.5]}
    assert read_versioned_json(_write(tmp_path, meta), DatasetError, version=1, name="kinetween-dataset") == meta
    with pytest.raises(CheckpointError, match=r"nope\.json: missing \(run this\)"):
        read_versioned_json(tmp_path / "nope.json", CheckpointError, version=1, missing=" (run this)")


def _skeleton(**change):
    parts = dict(names=("root", "a", "b"), parents=(-1, 0, 1), offsets=np.zeros((3, 3)),
                 channels=(("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
                           ("Zrotation",), ()), end_sites={2: np.zeros(3)})
    return Skeleton(**(parts | change))


@pytest.mark.parametrize("change,message", [
    ({"names": ("root", "a", "a")}, r"skeleton\.names: joint names must be distinct"),
    ({"parents": (-1, 2, 0)}, r"skeleton\.parents: joint 'a' has parent 2"),
    ({"channels": (("Xposition",), ("Wrotation",), ())}, r"skeleton\.channels: joint 'a'"),
    ({"channels": (("Xposition",), ("Zrotation", "Zrotation"), ())}, r"skeleton\.channels: joint 'a'"),
    ({"offsets": np.full((3, 3), np.nan)}, r"skeleton\.offsets: not finite"),
    ({"end_sites": {5: np.zeros(3)}}, r"skeleton\.end_sites: 5 is not a joint index"),
    ({"names": ("root", "a")}, r"must agree in length"),
])
def test_the_skeleton_checks_its_own_structure(change, message):
    _skeleton()  # the unchanged one is fine
    with pytest.raises(ValueError, match=message):
        _skeleton(**change)
