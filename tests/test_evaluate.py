"""Tests for kinetween.evaluation: the shared canonicalisation, the evaluator, evaluate(), the report and the CLI.

Everything runs on one thread on the sample clips; the golden numbers pin the baselines on the sample dataset's
test windows (LaFAN1 style), so a change to the canonicalisation or the scoring shows up here.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from kinetween.cli import main
from kinetween.data.dataset import iterate_windows, load_dataset
from kinetween.data.features import canonicalize_window, features_to_motion, reference_frame, rotate_about_up
from kinetween.data.kinematics import forward_kinematics
from kinetween.errors import CheckpointError, ConfigError
from kinetween.evaluation.canonical import canonicalize, global_poses
from kinetween.evaluation.evaluate import CONTEXT, TRANSITIONS, evaluate, score_transition
from kinetween.evaluation.evaluator import load_evaluator, train_evaluator
from kinetween.evaluation.report import write_json, write_report
from kinetween.sampling.baselines import interpolation

REAL = Path(__file__).parent / "fixtures" / "real"
METHODS = ("zero_velocity", "interpolation", "model", "model_best_of_n")
# evaluate(None, sample_dataset, quick=True)["inbetweening"]: L2Q, L2P, NPSS, MPE (cm) at transitions 5, 15, 30.
# (L2P moved when splits became a function of clip names: the sample set's validation clip, and with it the
# training windows behind L2P's z-scoring, changed; the test windows and every other figure did not.)
GOLDEN = {
    "zero_velocity": {"5": {"l2q": 0.57909255, "l2p": 2.1687455, "npss": 0.0053866419, "mpe": 12.734168},
                      "15": {"l2q": 0.85700415, "l2p": 2.8660476, "npss": 0.036893484, "mpe": 34.146635},
                      "30": {"l2q": 1.3385891, "l2p": 4.9449102, "npss": 0.11148448, "mpe": 65.338696}},
    "interpolation": {"5": {"l2q": 0.29955392, "l2p": 1.2493178, "npss": 0.0039004939, "mpe": 2.8658663},
                      "15": {"l2q": 0.53811390, "l2p": 2.3018199, "npss": 0.029381607, "mpe": 7.7475857},
                      "30": {"l2q": 0.66113032, "l2p": 3.1512817, "npss": 0.096397076, "mpe": 15.021122}},
}


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def evaluator_dir(tmp_path_factory, sample_dataset):
    out = tmp_path_factory.mktemp("evaluator") / "ev"
    info = train_evaluator(sample_dataset, out, steps=8, batch_size=8)
    return out, info


@pytest.fixture(scope="module")
def test_windows(sample_dataset):
    ds = load_dataset(sample_dataset)
    b = next(iterate_windows(ds, "test"))
    return ds, b


# ---------------------------------------------------------------- canonicalisation

def test_global_poses_match_features_to_motion_and_fk(test_windows):
    ds, b = test_windows
    x = canonicalize_window(b.features.double(), b.yaw.double(), 3)
    rot, pos = global_poses(x, ds.layout, ds.skeleton)
    m = features_to_motion(x[0].numpy(), ds.layout, ds.skeleton, ds.fps)
    g_rot, g_pos = forward_kinematics(m.local_rotations, m.local_positions, ds.skeleton.parents)
    assert np.allclose(pos[0].numpy(), g_pos, atol=1e-6)
    assert np.allclose(rot[0].numpy(), g_rot, atol=1e-9)


def test_canonicalize_removes_any_global_yaw_and_translation(test_windows):
    ds, b = test_windows
    world = b.features.double()
    moved, _ = rotate_about_up(world, b.yaw.double(), 1.1)
    moved = torch.cat([moved[..., :3] + torch.tensor([250.0, 0.0, -80.0], dtype=torch.float64), moved[..., 3:]], -1)
    a = canonicalize(world, ds.layout, ds.skeleton, reference_index=CONTEXT - 1)
    c = canonicalize(moved, ds.layout, ds.skeleton, reference_index=CONTEXT - 1)
    assert np.allclose(a.positions, c.positions, atol=1e-6)
    # The reference frame: trajectory joint above the origin, facing +Z.
    traj = ds.layout.trajectory_joint
    assert np.allclose(a.positions[:, CONTEXT - 1, traj, [0, 2]], 0.0, atol=1e-6)
    again = reference_frame(canonicalize_window(world, b.yaw.double(), CONTEXT - 1), ds.layout, ds.skeleton.parents,
                            CONTEXT - 1)
    assert float(again.yaw.abs().max()) < 1e-5


def test_scoring_exact_copies_gives_zero_and_an_error_gives_more(test_windows):
    ds, b = test_windows
    x = canonicalize_window(b.features.double(), b.yaw.double(), 0)[:, :CONTEXT + 31].float()
    mean, std = np.zeros((ds.skeleton.num_joints, 3)), np.ones((ds.skeleton.num_joints, 3))
    truth = canonicalize(x, ds.layout, ds.skeleton, reference_index=CONTEXT - 1)
    frames = slice(CONTEXT, CONTEXT + 30)
    assert score_transition(truth, truth, frames, mean, std) == {"l2q": 0.0, "l2p": 0.0, "npss": 0.0, "mpe": 0.0}
    # A baseline whose keys are every frame reproduces the truth exactly, so it scores 0 as well.
    copy = interpolation(x, torch.ones(x.shape[:2], dtype=torch.bool))
    assert score_transition(canonicalize(copy, ds.layout, ds.skeleton, frame=reference_frame(
        x, ds.layout, ds.skeleton.parents, CONTEXT - 1)), truth, frames, mean, std)["l2p"] == 0.0
    shifted = x.clone()
    shifted[:, :, 0] += 10.0  # 10 cm sideways: L2P = 10 / std per frame, L2Q unchanged
    s = score_transition(canonicalize(shifted, ds.layout, ds.skeleton, frame=reference_frame(
        x, ds.layout, ds.skeleton.parents, CONTEXT - 1)), truth, frames, mean, std)
    J = len(truth.moving)
    assert s["l2p"] == pytest.approx(10.0 * np.sqrt(J), rel=1e-5)
    assert s["mpe"] == pytest.approx(10.0, rel=1e-5)  # every joint 10 cm off
    assert s["l2q"] == pytest.approx(0.0, abs=1e-9)


# ---------------------------------------------------------------- evaluator

def test_evaluator_trains_saves_and_loads(evaluator_dir, test_windows):
    out, info = evaluator_dir
    assert (out / "evaluator.safetensors").is_file() and (out / "config.json").is_file()
    v = info["validation"]
    assert v["rmse_normalised"] > 0 and v["rmse_cm"] > 0
    assert info["parameters"] * 4 < 2.5e6  # stays a small shipped asset
    ev = load_evaluator(out)
    ds, b = test_windows
    x = canonicalize_window(b.features.double(), b.yaw.double(), 0).float()
    emb = ev.embed_features(x, b.pad_mask)
    assert emb.shape == (len(x), 256) and np.isfinite(emb).all()
    again = load_evaluator(out).embed(ev.normalizer.normalize(x), b.pad_mask)
    assert np.array_equal(emb, again)
    with pytest.raises(CheckpointError, match="config.json"):
        load_evaluator(out.parent / "missing")


# ---------------------------------------------------------------- evaluate

def test_baselines_golden_values_and_published_relations(sample_dataset):
    r = evaluate(None, sample_dataset, quick=True, progress=False)
    bench = r["inbetweening"]
    assert set(bench) == {"zero_velocity", "interpolation"}
    for T in ("15", "30"):
        assert bench["zero_velocity"][T]["l2p"] > bench["interpolation"][T]["l2p"]
        assert bench["zero_velocity"][T]["l2q"] > bench["interpolation"][T]["l2q"]
    assert r["config"]["benchmark_windows"] == 2
    # Golden baselines: the full LaFAN1-protocol table on the sample dataset's test windows.
    assert bench == {m: {T: pytest.approx(cell, rel=1e-4) for T, cell in by_t.items()} for m, by_t in GOLDEN.items()}
    assert r["config"]["data_hash"] == load_dataset(sample_dataset).meta["data_hash"]
    assert not Path(r["config"]["data"]).is_absolute()
    assert r["distribution"] == {"skipped": "no evaluator given"}
    one = evaluate(None, sample_dataset, quick=True, progress=False, bench_windows=1)
    assert one["config"]["benchmark_windows"] == 1
    assert one["inbetweening"]["interpolation"]["15"]["l2p"] != bench["interpolation"]["15"]["l2p"]


def _check_schema(r, with_model=True):
    methods = METHODS if with_model else METHODS[:2]
    assert set(r) >= {"inbetweening", "distribution", "physical", "config"}
    for m in methods:
        for T in TRANSITIONS:
            cell = r["inbetweening"][m][str(T)]
            assert set(cell) == {"l2p", "l2q", "npss", "mpe"}
            assert all(isinstance(v, float) and np.isfinite(v) for v in cell.values())
    json.dumps({k: v for k, v in r.items()}, allow_nan=False)


def test_quick_evaluate_on_the_dataset_returns_the_schema(tiny_model, sample_dataset, evaluator_dir, tmp_path):
    r = evaluate(tiny_model, sample_dataset, evaluator_path=evaluator_dir[0], quick=True, samples=2, progress=False)
    _check_schema(r)
    assert "skipped" in r["distribution"]  # one test window of 75 frames: too few for FID
    best, mean = r["inbetweening"]["model_best_of_n"], r["inbetweening"]["model"]
    assert all(best[str(T)]["l2p"] <= mean[str(T)]["l2p"] + 1e-12 for T in TRANSITIONS)
    ph = r["physical"]
    assert ph["keyframe_error_m"]["model"]["lafan_15"] > 0  # measured before the overwrite
    assert set(ph["seam_jerk"]) >= {"real", "interpolation", "model", "model_blend2"}
    write_json(r, tmp_path / "r.json")
    assert json.loads((tmp_path / "r.json").read_text())["config"]["samples"] == 2


def test_quick_evaluate_on_a_bvh_folder_with_distribution_and_report(tiny_model, evaluator_dir, tmp_path):
    r = evaluate(tiny_model, REAL, evaluator_path=evaluator_dir[0], quick=True, samples=2, repeats=2,
                 progress=False)
    _check_schema(r)
    d = r["distribution"]
    assert d["sizes"]["real_windows"] >= 4 and d["sizes"]["repeats"] == 2
    for k in ("10", "20"):
        # FID is clamped at 0, so ">= 0" cannot fail; two small sets of different motions are never at 0.
        assert d["model"][k]["fid"]["mean"] > 0 and d["model"][k]["multimodality"]["mean"] > 0
        assert d["interpolation"][k]["diversity"]["mean"] > 0
    assert d["real"]["fid"]["ci95"] is not None
    assert "test clips" in r["config"]["position_stats"]
    fs = r["physical"]["foot_skating"]
    assert 0 <= fs["real"]["ratio"] <= 1 and set(fs["model"]) == {"10", "20"}
    paths = write_report(r, tmp_path / "rep" / "report.md")
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "Interpolation" in text and "FID" in text and "Real" in text and "×)" in text
    assert all(p.is_file() for p in paths) and (tmp_path / "rep" / "report_transitions.png").is_file()
    assert (tmp_path / "rep" / "report_example_0.png").stat().st_size > 1000


def test_a_bvh_folder_without_model_or_evaluator_is_a_clean_error():
    with pytest.raises(ConfigError, match="model or an evaluator"):
        evaluate(None, REAL, progress=False)


# ---------------------------------------------------------------- CLI

def test_cli_evaluate_writes_json(tiny_checkpoint, sample_dataset, evaluator_dir, tmp_path, capsys):
    out = tmp_path / "e.json"
    code = main(["evaluate", "--checkpoint", str(tiny_checkpoint), "--data", str(sample_dataset), "--evaluator",
                 str(evaluator_dir[0]), "--json", str(out), "--quick", "--samples", "2", "--num-inference-steps", "5"])
    assert code == 0
    r = json.loads(out.read_text())
    assert r["config"]["num_inference_steps"] == 5 and "examples" not in r
    assert set(r["inbetweening"]) == set(METHODS)
    assert "L2P" in capsys.readouterr().out


def test_cli_evaluate_without_an_evaluator_names_the_flag(sample_dataset, tmp_path, capsys):
    code = main(["evaluate", "--method-only", "baselines", "--data", str(sample_dataset), "--evaluator",
                 str(tmp_path / "none")])
    assert code == 1
    assert "--evaluator" in capsys.readouterr().err


def test_validation_benchmark_scores_ratios_and_both_pops(tiny_model, sample_dataset):
    from kinetween.evaluation.evaluate import validation_benchmark

    ds = load_dataset(sample_dataset)
    a = validation_benchmark(tiny_model, ds, split="train", windows=8)  # the sample clips' val split is too short
    assert set(a) == {"score", "ratio_5", "ratio_15", "ratio_30", "mpe_ratio_5", "mpe_ratio_15", "mpe_ratio_30", "pop",
                      "pop_keys"}
    assert all(np.isfinite(v) and v > 0 for v in a.values())
    penalty = max(0.0, a["pop"] - 1.5) + max(0.0, a["pop_keys"] - 1.5)
    assert a["score"] == pytest.approx(np.mean([a["ratio_5"], a["ratio_15"], a["ratio_30"]]) + 0.1 * penalty)
    assert validation_benchmark(tiny_model, ds, split="train", windows=8) == a  # seeded: the same checkpoint scores the same


# ---------------------------------------------------------------- other rigs

def test_a_bvh_folder_of_another_rig_is_retargeted_onto_the_body(tiny_model, tmp_path):
    """The walk on a Mixamo-named, Z-up, metre, A-pose rig with extra joints (tests/test_retarget.py) is scored
    on the model's body: the same windows, and the same joint positions to a tenth of a cm, as the walk's own
    clip; the file is listed as retargeted (no body joint absent); a skeleton that does not map is one error
    naming the file."""
    import shutil

    from test_retarget import everything
    from kinetween.data.bvh import load_bvh, save_bvh
    from kinetween.data.kinematics import global_positions
    from kinetween.errors import DatasetError
    from kinetween.evaluation.evaluate import load_test_data

    walk = REAL / "dataset-1_walk_happy_002.bvh"
    (tmp_path / "own").mkdir()
    (tmp_path / "rig").mkdir()
    shutil.copy(walk, tmp_path / "own" / walk.name)
    save_bvh(everything(load_bvh(walk)), tmp_path / "rig" / "mixamo_walk.bvh")
    own, _ = load_test_data(tmp_path / "own", tiny_model)
    rig, _ = load_test_data(tmp_path / "rig", tiny_model)
    assert rig.meta["retargeted"] == {str(tmp_path / "rig" / "mixamo_walk.bvh"): []} and own.meta["retargeted"] == {}
    assert np.array_equal(rig.arrays["windows_test"], own.arrays["windows_test"])
    pa, pb = (global_positions(features_to_motion(d.arrays["features"], d.layout, d.skeleton, d.fps))
              for d in (rig, own))
    assert np.linalg.norm(pa - pb, axis=-1).max() < 0.1
    r = evaluate(tiny_model, tmp_path / "rig", quick=True, progress=False)
    assert r["config"]["retargeted"] == rig.meta["retargeted"] and r["config"]["source"] == "bvh"
    shutil.copy(REAL.parent / "synthetic_root_positions.bvh", tmp_path / "rig" / "no_arms.bvh")
    with pytest.raises(DatasetError, match=r"no_arms\.bvh: skeleton does not match the checkpoint's and does not "
                                           r"map onto its body: left arm"):
        load_test_data(tmp_path / "rig", tiny_model)
