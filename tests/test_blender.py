"""Blender for real: kinetween's BVH and glTF output imported with Blender's own importers (headless), the bone
heads compared with kinetween's forward kinematics. Skipped where Blender cannot be found.

Blender runs once for all files (tests/blender_script.py), about 5-10 s. Axis conventions: BVH imported with
axis_forward='-Z', axis_up='Y' and glTF (Y up) both land a point (x, y, z) at Blender (x, -z, y); BVH keeps its
units (cm here), glTF is metres.
"""

import json
import os
import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest

from kinetween.assets import BLENDER_EXPORT_POSES
from kinetween.cli import main
from kinetween.data.amass import NeutralSkeletonWarning, load_amass
from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.kinematics import global_positions
from kinetween.gltf import save_gltf

HERE = Path(__file__).parent
CLIP = HERE / "fixtures" / "real" / "dataset-2_run_active_001.bvh"
EXPORT_HELPER = BLENDER_EXPORT_POSES
KEY_FRAMES = [0, 7, 19]  # source frames exported as key poses
BLENDER = os.environ.get("KINETWEEN_BLENDER") or shutil.which("blender")

pytestmark = [pytest.mark.blender,
              pytest.mark.skipif(BLENDER is None, reason="Blender not found (not on PATH and KINETWEEN_BLENDER "
                                                         "unset); install Debian's blender package to run these")]


def to_blender(p):
    """(..., 3) Y-up points -> Blender's Z-up (x, -z, y)."""
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """Each file kinetween wrote, its motion, the scale to Blender units, and what Blender made of it."""
    tmp = tmp_path_factory.mktemp("blender")
    clip = load_bvh(CLIP)
    assert main(["convert", str(CLIP), str(tmp / "run.bvh")]) == 0
    assert main(["convert", str(CLIP), str(tmp / "run.glb")]) == 0
    rng = np.random.default_rng(0)
    T = 20
    upright = np.r_[np.pi / 2, np.zeros(155)]  # the AMASS root orientation of a standing subject
    np.savez(tmp / "amass.npz", poses=np.cumsum(rng.normal(0, 0.05, (T, 156)), axis=0) + upright,
             trans=np.cumsum(rng.normal(0, 0.02, (T, 3)), axis=0), mocap_framerate=np.array(30.0),
             betas=np.zeros(16), gender=np.array("female"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NeutralSkeletonWarning)
        amass = load_amass(tmp / "amass.npz")
    save_bvh(amass, tmp / "amass.bvh")
    save_gltf(amass, tmp / "amass.glb")
    cases = [("run.bvh", clip, 1.0), ("run.glb", clip, 0.01), ("amass.bvh", amass, 1.0), ("amass.glb", amass, 0.01)]
    jobs = []
    for name, m, _ in cases:
        bvh = name.endswith(".bvh")
        first = 1 if bvh else 0  # BVH frame k is Blender frame 1 + k; glTF time k / fps is frame k
        frames = sorted({0, 1, m.num_frames // 3, m.num_frames // 2, m.num_frames - 1})
        jobs.append({"kind": "bvh" if bvh else "gltf", "path": str(tmp / name), "fps": m.fps,
                     "frames": [first + k for k in frames], "source_frames": frames})
        # The "Use it from Blender" way back: key poses out through kinetween's Blender helper (glTF is in metres).
        jobs[-1].update(helper=str(EXPORT_HELPER), export_poses=str(tmp / f"keys_{name}.bvh"),
                        export_frames=[first + k for k in KEY_FRAMES], export_scale=1.0 if bvh else 100.0)
    (tmp / "jobs.json").write_text(json.dumps(jobs))
    proc = subprocess.run([BLENDER, "-b", "--factory-startup", "--python", str(HERE / "blender_script.py"), "--",
                           str(tmp / "jobs.json"), str(tmp / "out.json")], capture_output=True, text=True, timeout=180)
    if "No module named 'numpy'" in proc.stdout + proc.stderr:
        pytest.fail("Blender's Python has no numpy, which its glTF importer needs: apt-get install python3-numpy")
    assert proc.returncode == 0 and (tmp / "out.json").exists(), proc.stdout[-3000:] + proc.stderr[-3000:]
    results = json.loads((tmp / "out.json").read_text())
    return [(name, m, scale, job, res) for (name, m, scale), job, res in zip(cases, jobs, results)]


@pytest.mark.parametrize("index", range(4), ids=["run.bvh", "run.glb", "amass.bvh", "amass.glb"])
def test_blender_imports_bones_frames_and_positions(imported, index):
    name, m, scale, job, res = imported[index]
    assert res["armatures"] == 1
    assert sorted(res["bones"]) == sorted(m.skeleton.names)
    T = m.num_frames
    assert res["frame_range"] == ([1.0, float(T)] if name.endswith(".bvh") else [0.0, float(T - 1)])
    fk = to_blender(global_positions(m)) * scale  # (T, J, 3) in Blender's units
    worst = 0.0
    for frame, k in zip(job["frames"], job["source_frames"]):
        heads = res["heads"][str(frame)]
        got = np.array([heads[n] for n in m.skeleton.names])
        worst = max(worst, np.abs(got - fk[k]).max() / scale)  # in the data's units (cm)
    print(f"{name}: largest bone-head difference {worst:.2e} cm")  # shown with pytest -s
    assert worst < 0.1, f"{name}: bone heads differ from kinetween's FK by {worst:.4f} cm"
    if name.endswith(".glb"):
        assert len(res["meshes"]) == 1  # the bone boxes, skinned to the armature


@pytest.mark.parametrize("index", range(4), ids=["run.bvh", "run.glb", "amass.bvh", "amass.glb"])
def test_key_poses_exported_from_blender_load_back_in_kinetween(imported, index):
    """The helper writes one Y-up BVH frame per key pose, with kinetween's joint names and hierarchy, whose world
    positions are the original frames' (so ``kinetween inbetween --poses`` reads them as they look in Blender)."""
    name, m, _, job, _ = imported[index]
    keys = load_bvh(job["export_poses"])
    assert keys.num_frames == len(KEY_FRAMES) and keys.fps == pytest.approx(m.fps, rel=1e-4)
    assert sorted(keys.skeleton.names) == sorted(m.skeleton.names)
    order = [keys.skeleton.index(n) for n in m.skeleton.names]
    parent_names = [m.skeleton.names[p] if p >= 0 else None for p in m.skeleton.parents]
    assert [keys.skeleton.names[keys.skeleton.parents[j]] if keys.skeleton.parents[j] >= 0 else None
            for j in order] == parent_names
    err = np.abs(global_positions(keys)[:, order] - global_positions(m)[KEY_FRAMES]).max()
    print(f"{name}: key poses exported from Blender differ by {err:.2e} cm")
    assert err < 0.1
