"""Preparing a dataset from clips of other rigs: a rig built from the walk (tests/test_retarget.py's builders) is
retargeted onto the body with the walk's own joint positions and an unmappable one refused, a real rig from
../shared/data (when present) has its absent joints named, and clips on the body are kept when other rigs are
more."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.dataset import load_dataset
from kinetween.data.features import features_to_motion
from kinetween.data.prepare import prepare
from dataset_helpers import CLIPS, REAL, _clip_index


# --------------------------------------------------------------------------------------- other rigs

def test_another_rig_is_retargeted_onto_the_body_and_an_unmappable_one_refused(tmp_path):
    """The sample clips, the walk on a Mixamo-named, Z-up, metre, A-pose rig with a split spine, a twist bone
    and fingers (tests/test_retarget.py), and a skeleton without arms: one dataset, the rig's clip on the body
    (its entry says so, no body joint absent) with the walk's own joint positions, the armless one refused."""
    from test_retarget import everything
    from kinetween.data.kinematics import global_positions

    src = tmp_path / "src"
    src.mkdir()
    for name in CLIPS:
        shutil.copy(REAL / name, src / name)
    walk = load_bvh(REAL / "dataset-1_walk_happy_002.bvh")
    save_bvh(everything(walk), src / "zz_mixamo_walk.bvh")
    shutil.copy(REAL.parent / "synthetic_root_positions.bvh", src / "zz_no_arms.bvh")
    with pytest.warns(UserWarning, match="zz_no_arms.bvh.*does not map onto the body: left arm"):
        summary = prepare(src, tmp_path / "ds", workers=1, progress=False)
    ds = load_dataset(tmp_path / "ds")
    assert len(summary.retargeted) == 1 and "zz_mixamo_walk.bvh" in summary.retargeted[0]
    assert len(summary.refused) == 1 and "zz_no_arms.bvh" in summary.refused[0]
    entry = ds.meta["clips"][_clip_index(ds, "zz_mixamo_walk.bvh")]
    assert entry["retargeted_from"].startswith(f"{everything(walk).skeleton.num_joints} joints, root ")
    assert entry["absent_joints"] == [] and ds.meta["counts"]["retargeted"] == 1
    assert all("retargeted_from" not in c for c in ds.meta["clips"] if not c["path"].startswith("zz_"))
    assert "retargeted (another rig onto the body): 1" in str(summary)
    # the retargeted sequence is the walk again: the same features as the walk's own clip, to a fraction of a cm
    seqs = {ds.meta["clips"][c]["path"]: i for i, (c, ph) in enumerate(zip(ds.arrays["sequence_clip"],
                                                                           ds.arrays["sequence_phase"])) if ph == 0}
    o = ds.arrays["sequence_offsets"]
    a, b = seqs["zz_mixamo_walk.bvh"], seqs["dataset-1_walk_happy_002.bvh"]
    fa, fb = ds.arrays["features"][o[a]:o[a + 1]], ds.arrays["features"][o[b]:o[b + 1]]
    assert fa.shape == fb.shape
    pa, pb = (global_positions(features_to_motion(f, ds.layout, ds.skeleton, ds.fps)) for f in (fa, fb))
    err = np.linalg.norm(pa - pb, axis=-1)
    assert err.max() < 0.1  # cm, every joint of every frame


@pytest.mark.skipif(not (Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu_salsa").is_dir(),
                    reason="../shared/data is not here")
def test_real_rigs_are_retargeted_with_their_absent_joints_named(tmp_path):
    from test_retarget import SHARED

    src = tmp_path / "src"
    src.mkdir()
    for name in CLIPS:
        shutil.copy(REAL / name, src / name)
    salsa = sorted((SHARED / "cmu_salsa").glob("*.bvh"))[:1]
    if not salsa:
        pytest.skip("no BVH in cmu_salsa")
    shutil.copy(salsa[0], src / "zz_salsa.bvh")
    summary = prepare(src, tmp_path / "ds", workers=1, progress=False)
    ds = load_dataset(tmp_path / "ds")
    entry = ds.meta["clips"][_clip_index(ds, "zz_salsa.bvh")]
    assert "retargeted_from" in entry and len(summary.retargeted) == 1
    assert any(j.startswith("Toe") for j in entry["absent_joints"])  # cmu_salsa has no toes (issue 27)


def test_clips_on_the_body_are_kept_when_other_rigs_are_more(tmp_path):
    """One clip on the training skeleton and two on another rig: the body's clip is kept as it is and the other
    rig's two are retargeted onto it (the body is the target, not the larger group)."""
    from test_retarget import everything

    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(REAL / CLIPS[0], src / CLIPS[0])
    for name in CLIPS[1:3]:
        save_bvh(everything(load_bvh(REAL / name)), src / f"rig_{name}")
    summary = prepare(src, tmp_path / "ds", workers=1, progress=False)
    ds = load_dataset(tmp_path / "ds")
    assert tuple(ds.skeleton.names) == tuple(load_bvh(REAL / CLIPS[0]).skeleton.names)
    assert len(summary.retargeted) == 2 and not summary.refused
    assert sorted(c["path"] for c in ds.meta["clips"] if "retargeted_from" in c) == \
        sorted(f"rig_{n}" for n in CLIPS[1:3])
