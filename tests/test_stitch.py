"""Stitching at the clips' rate: placement that lets the body change speed, seams that continue the motion
(no pop beyond the clips' own), the clip-rate baselines, and the stitching benchmark on a tiny set."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from kinetween.assets import CLIPS
from kinetween.data.bvh import load_bvh
from kinetween.data.features import make_layout
from kinetween.data.kinematics import global_positions
from kinetween.errors import DatasetError
from kinetween.evaluation.stitching import (ACC_FLOOR, SPEED_FLOOR, done_when, load_stitch_clips,
                                            stitching_benchmark)
from kinetween.sampling.inbetween import SampleConfig
from kinetween.sampling.stitch import (_ground_track, entry_velocity, exit_velocity, place_after, stitch)

RUN, WALK = CLIPS / "dataset-2_run_active_001.bvh", CLIPS / "dataset-1_walk_happy_002.bvh"
FAST = SampleConfig(num_inference_steps=4)


@pytest.fixture(scope="module")
def clips():
    return load_bvh(RUN), load_bvh(WALK)


@pytest.fixture(scope="module")
def layout(clips):
    return make_layout(list(clips))


def test_placement_covers_the_gap_between_exit_and_entry_speed(clips, layout):
    a, b = clips
    v_exit, v_entry = (np.linalg.norm(v) for v in (exit_velocity(a, layout), entry_velocity(b, layout)))
    assert v_exit > 2 * v_entry  # a run into a walk
    for transition in (15, 30, 60):
        gap = (transition + 1) / a.fps
        placed = place_after(a, b, layout, gap)
        p_end, yaw_end = (x[0] for x in _ground_track(a, layout, [a.num_frames - 1]))
        p_start, yaw_start = (x[0] for x in _ground_track(placed, layout, [0]))
        speed = np.linalg.norm(p_start - p_end) / gap
        assert 0.9 * v_entry < speed < v_exit  # neither A's speed all the way nor B's
        assert abs(speed - 0.5 * (v_exit + v_entry)) < 0.15 * v_exit
        assert abs(np.angle(np.exp(1j * (yaw_end - yaw_start)))) < 1e-6  # B faces where A ends facing
        # B's own motion is kept: same speeds, same height
        assert np.allclose(np.linalg.norm(entry_velocity(placed, layout)), v_entry)
        assert np.allclose(global_positions(placed)[:, 1, 1], global_positions(b)[:, 1, 1])


@pytest.mark.parametrize("method", ["interpolation", "crossfade"])
def test_clip_rate_baselines_need_no_model(clips, layout, method):
    a, b = clips
    out = stitch(None, [a, b], transition=20, method=method, layout=layout)
    assert out.num_frames == a.num_frames + 20 + b.num_frames and out.fps == a.fps
    assert np.array_equal(out.local_rotations[:a.num_frames], a.local_rotations)
    placed = place_after(a, b, layout, 21 / a.fps)
    assert np.allclose(out.local_positions[a.num_frames + 20:], placed.local_positions)
    kept = stitch(None, [a, b], transition=20, method=method, layout=layout, keep_placement=True)
    assert np.array_equal(kept.local_positions[a.num_frames + 20:], b.local_positions)


def _seam_report(out, a, b, transition):
    """Hips speed change and peak acceleration at both seams against the clips' own 99th percentiles."""
    def series(m):
        p = global_positions(m)[:, 1:] * 0.01
        speed = np.linalg.norm(np.diff(p[:, 0], axis=0), axis=-1) * m.fps
        acc = np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=-1).max(axis=1) * m.fps ** 2
        return np.abs(np.diff(speed)), acc  # both indexed from frame 1
    own = [series(c) for c in (a, b)]
    jump_lim = max(np.percentile(np.concatenate([o[0] for o in own]), 99), SPEED_FLOOR)
    acc_lim = max(np.percentile(np.concatenate([o[1] for o in own]), 99), ACC_FLOOR)
    dspeed, acc = series(out)
    s_a, s_b = a.num_frames, a.num_frames + transition
    jumps = [dspeed[[s - 2, s - 1]].max() for s in (s_a, s_b)]  # frames s-1, s
    accs = [acc[[s_a - 2, s_a - 1, s_a]].max(), acc[[s_b - 3, s_b - 2, s_b - 1]].max()]
    return np.array(jumps) / jump_lim, np.array(accs) / acc_lim


@pytest.mark.parametrize("transition", [15, 30])
def test_stitch_has_no_seam_pop_beyond_the_clips_own(tiny_model, clips, transition):
    a, b = clips
    out = stitch(tiny_model, [a, b], transition=transition, config=FAST)
    assert out.num_frames == a.num_frames + transition + b.num_frames and out.fps == a.fps
    assert np.array_equal(out.local_rotations[:a.num_frames], a.local_rotations)
    jumps, accs = _seam_report(out, a, b, transition)
    assert jumps.max() <= 1.0, jumps
    assert accs.max() <= 1.5, accs
    # without the seam blend the tiny model's transition pops (so the test can fail)
    from kinetween.sampling import stitch as S

    raw = S.transition_between(tiny_model, a, place_after(a, b, S._layout_for(tiny_model.layout, a),
                                                          (transition + 1) / a.fps),
                               transition=transition, config=FAST, seed=1, blend_s=0)
    _, placed = raw, place_after(a, b, S._layout_for(tiny_model.layout, a), (transition + 1) / a.fps)
    from kinetween.data.motion import Motion

    joined = Motion(a.skeleton, a.fps, np.concatenate([a.local_rotations, raw.local_rotations,
                                                       placed.local_rotations]),
                    np.concatenate([a.local_positions, raw.local_positions, placed.local_positions]))
    raw_jumps, raw_accs = _seam_report(joined, a, b, transition)
    assert max(raw_jumps.max(), raw_accs.max() / 1.5) > 1.0


def test_stitch_keeps_placement_when_asked(tiny_model, clips):
    a, b = clips
    out = stitch(tiny_model, [a, b], transition=16, config=FAST, keep_placement=True)
    assert np.array_equal(out.local_positions[a.num_frames + 16:], b.local_positions)


def test_benchmark_runs_on_a_tiny_set(tiny_model, tmp_path):
    r = stitching_benchmark(tiny_model, clips=CLIPS, pairs=2, seconds=(0.5, 1.0), config=FAST)
    assert r["config"]["pairs"] == 2 and r["config"]["fps"] == 30 and r["config"]["transition_frames"]["0.5"] == 15
    for method in ("model", "interpolation", "crossfade"):
        for s in ("0.5", "1.0"):
            d = r["methods"][method][s]
            assert d["seams"] == 4 and 0 <= d["hips_jump_within_own"] <= 1 and d["odd_even"]["median"] >= 1
            assert d["foot_skating"] >= 0 and d["acc_ratio"]["median"] > 0
    model, interp = r["methods"]["model"]["0.5"], r["methods"]["interpolation"]["0.5"]
    assert model["hips_jump_within_own"] >= interp["hips_jump_within_own"]
    checks = done_when(r)
    assert set(checks) == {"0.5", "1.0"} and set(checks["0.5"]) == {"hips_jump", "acc", "odd_even", "beats_baselines"}
    json.dumps(r, allow_nan=False)  # JSON-ready
    base = stitching_benchmark(None, clips=CLIPS, pairs=1, seconds=(0.5,))
    assert set(base["methods"]) == {"interpolation", "crossfade"}


def test_benchmark_fid_of_transitions_with_the_shipped_evaluator():
    """The transitions' FID: finite and positive for every method and length, with the real-vs-real reference."""
    from kinetween.evaluation.evaluate import DEFAULT_EVALUATOR
    from kinetween.evaluation.evaluator import load_evaluator

    ev = load_evaluator(DEFAULT_EVALUATOR)
    r = stitching_benchmark(None, clips=CLIPS, pairs=3, seconds=(1.0,), evaluator=ev)
    fid = r["fid"]
    assert set(fid) == {"interpolation", "crossfade", "real", "sizes"} and 1 <= fid["sizes"]["per_set"] <= 3
    assert all(np.isfinite(fid[m]["1.0"]) and fid[m]["1.0"] > 0 for m in ("interpolation", "crossfade"))
    assert np.isfinite(fid["real"]) and fid["real"] > 0
    json.dumps(r, allow_nan=False)


def test_benchmark_clips_from_a_prepared_dataset(sample_dataset, tmp_path):
    meta = json.loads((sample_dataset / "meta.json").read_text())
    split = next(c["split"] for c in meta["clips"])
    names, motions = load_stitch_clips(sample_dataset, split)
    assert names and all(m.fps == 30 for m in motions)
    moved = tmp_path / "moved"
    shutil.copytree(sample_dataset, moved)
    meta["roots"] = ["no/such/folder"]
    (moved / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="--stitch-clips"):
        load_stitch_clips(moved, split)
    names, _ = load_stitch_clips(moved, split, clips=CLIPS)  # a BVH folder instead
    assert len(names) == 3
