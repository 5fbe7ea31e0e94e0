"""What the dataset tests share (test_dataset.py, test_dataset_frames.py, test_dataset_batches.py,
test_dataset_rigs.py): the five real sample clips, a source folder of them plus a malformed, a too-short and a
differing clip (``source``), the dataset prepared from it once per test module (``prepared``: the summary, the
loaded dataset and the warnings), and a clip's index in a dataset."""

import shutil
from pathlib import Path

import pytest

from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.dataset import load_dataset
from kinetween.data.prepare import prepare

REAL = Path(__file__).parent / "fixtures" / "real"
CLIPS = sorted(p.name for p in REAL.glob("*.bvh"))
SHORT = "dataset-2_run_active_001.bvh"  # 68 frames at 30 fps -> 34 at 15 fps: shorter than a 75-frame window


@pytest.fixture(scope="module", name="source")
def source_fixture(tmp_path_factory):
    """The real clips (two in a subfolder), a malformed file, a clip too short to keep, and one whose forearm is
    longer (a different skeleton)."""
    src = tmp_path_factory.mktemp("src")
    (src / "sub").mkdir()
    for i, name in enumerate(CLIPS):
        shutil.copy(REAL / name, src / ("sub" if i < 2 else ".") / name)
    (src / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n}\n")
    m = load_bvh(REAL / CLIPS[0])
    save_bvh(m.slice(0, 20), src / "tiny.bvh")  # 10 frames at 15 fps < min_frames 15
    arm = m.skeleton.index("LowerArm_L")
    pos = m.local_positions.copy()
    pos[:, arm] *= 1.5
    save_bvh(m.with_frames(m.local_rotations, pos), src / "zz_long_arm.bvh")
    return src


@pytest.fixture(scope="module", name="prepared")
def prepared_fixture(source, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "ds"
    with pytest.warns(UserWarning) as record:
        summary = prepare(source, out, workers=2, progress=False)
    return summary, load_dataset(out), [str(w.message) for w in record]


def _clip_index(ds, name):
    return next(i for i, c in enumerate(ds.meta["clips"]) if c["path"].endswith(name))
