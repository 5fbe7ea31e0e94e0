"""Which split (train / val / test) a clip belongs to: a function of the clip's own name, so that adding clips to a
dataset never moves the clips already there.

- A clip's *key* is its file name without the extension (``dataset-2_walk_active_003``), whatever folder or
  archive it was read from: the same take read from a folder or a zip lands in the same split.
- The 773 clips of ``../shared/data/bandai_namco`` keep the split they had when splits were a seeded permutation
  (``assets/splits/bandai_namco_pins.json``): figures measured before stay comparable, and no clip the shipped model
  was trained on moves into validation or test.
- Any other clip goes by a hash of its key: ``u = sha256(key)`` read as a number in [0, 1); train below 0.8, val
  below 0.9, test above (``SPLIT_FRACTIONS``).
- Tiny datasets (fewer than 10 clips): if validation or test would be empty, the training clips with the highest
  ``u`` fill them (test first), so that ``prepare`` on 3 clips still has a clip in each split. Such a dataset is
  not stable under additions, and is only for tests and demos.
"""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import PurePosixPath

import numpy as np

from kinetween.assets import SPLIT_PINS
from kinetween.errors import DatasetError

SPLITS = ("train", "val", "test")
SPLIT_FRACTIONS = (0.8, 0.1, 0.1)
PINS_FORMAT = "kinetween-split-pins"
RULE = "pinned bandai_namco clips, then sha256 of the clip's file stem (v1)"
_SMALL = 10  # below this many clips, empty val / test splits are filled from train


def clip_key(path: str) -> str:
    """The name a clip's split is a function of: its file stem (``a/b/dataset-1_bow_sad_001.bvh`` ->
    ``dataset-1_bow_sad_001``); a zip member's path counts like a folder path."""
    member = str(path).rpartition("::")[2]  # an archive's member (``data.sources``) by its own name
    return PurePosixPath(member.replace("\\", "/")).stem


def hash_unit(key: str) -> float:
    """``key`` hashed to a number in [0, 1), the same on every machine and Python."""
    return int.from_bytes(hashlib.sha256(key.encode("utf-8")).digest()[:8], "big") / 2.0 ** 64


@functools.lru_cache(maxsize=1)
def pinned_splits() -> dict[str, int]:
    """{clip key: split index} of the clips whose split is fixed (see the module docstring)."""
    try:
        doc = json.loads(SPLIT_PINS.read_text())
    except (OSError, ValueError) as err:
        raise DatasetError(f"{SPLIT_PINS}: cannot read the pinned splits: {err}") from None
    if not isinstance(doc, dict) or doc.get("format") != PINS_FORMAT or doc.get("format_version") != 1:
        raise DatasetError(f"{SPLIT_PINS}: not a {PINS_FORMAT} file of version 1")
    return {key: SPLITS.index(name) for name, keys in doc["splits"].items() for key in keys}


def split_of_key(key: str) -> int:
    """Split index (0 train, 1 val, 2 test) of one clip key, before the tiny-dataset rule."""
    pinned = pinned_splits().get(key)
    if pinned is not None:
        return pinned
    u = hash_unit(key)
    return 0 if u < SPLIT_FRACTIONS[0] else 1 if u < SPLIT_FRACTIONS[0] + SPLIT_FRACTIONS[1] else 2


def split_clips(keys: list[str]) -> np.ndarray:
    """(n,) split index per clip key (0 train, 1 val, 2 test); see the module docstring for the rule."""
    split = np.array([split_of_key(k) for k in keys], dtype=np.int64)
    n = len(keys)
    if 3 <= n < _SMALL:
        for s in (2, 1):
            if not (split == s).any():
                train = np.flatnonzero(split == 0)
                if len(train) > 1:
                    split[max(train, key=lambda i: (hash_unit(keys[i]), i))] = s
    elif n < 3:
        split[:] = 0
    return split
