"""The demo runs on the files shipped with the package (the shipped model and clips), scores a gap in every
shipped clip through the evaluation metrics, and writes its outputs."""

from __future__ import annotations

import math

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from kinetween.api import SHIPPED_MODEL, load_bvh
from kinetween.cli import main
from kinetween.data.kinematics import global_positions
from kinetween.demo import CLIPS, METHODS, format_summary, gap_error_cm, gap_plan, run_demo, variant_keys
from kinetween.evaluation.metrics import mean_position_error

SHIPPED_CLIPS = sorted(CLIPS.glob("*.bvh"))
needs_model = pytest.mark.skipif(not (SHIPPED_MODEL / "config.json").exists(),
                                 reason="no shipped model in this checkout")


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_gap_plan_is_two_seconds_or_the_longest_that_fits():
    assert gap_plan(179, 15) == {"gap": 30, "length": 50, "shortened": False,
                                 "keys": list(range(10)) + list(range(40, 50))}
    short = gap_plan(34, 15)
    assert short["gap"] == 14 and short["length"] == 34 and short["shortened"]
    assert short["keys"] == list(range(10)) + list(range(24, 34))
    assert gap_plan(20, 15) is None


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """``kinetween demo --out OUT`` run once: (OUT, the result run_demo gave the command, what it printed)."""
    import contextlib
    import io

    import kinetween.demo

    out, results, printed = tmp_path_factory.mktemp("demo"), [], io.StringIO()

    def recorded(*args, **kwargs):
        results.append(run_demo(*args, **kwargs))
        return results[-1]

    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(printed):
        mp.setattr(kinetween.demo, "run_demo", recorded)
        assert main(["demo", "--out", str(out)]) == 0
    assert len(results) == 1
    return out, results[0], printed.getvalue()


@needs_model
def test_demo_scores_every_shipped_clip_consistently_with_its_files(demo_run):
    out, r, _ = demo_run
    assert [row["clip"] for row in r["clips"]] == [p.stem for p in SHIPPED_CLIPS] and not r["skipped"]
    for row in r["clips"]:
        plan = gap_plan(load_bvh(CLIPS / f"{row['clip']}.bvh").resample(r["fps"]).num_frames, r["fps"])
        assert row["gap_frames"] == plan["gap"] and row["shortened"] == plan["shortened"]
        files = {k: load_bvh(v) for k, v in row["files"].items()}
        truth = files["truth"]
        assert all(m.num_frames == row["frames"] == plan["length"] and m.fps == r["fps"] for m in files.values())
        for m in METHODS:
            e = row["errors_cm"][m]
            assert math.isfinite(e) and e > 0
            # The printed number is the metric of the written files (BVH stores 6 decimals).
            assert gap_error_cm(files[m], truth, row["gap_frames"]) == pytest.approx(e, rel=1e-3, abs=1e-3)
            # Key poses are met: the frames around the gap are the real ones.
            keys = plan["keys"]
            assert mean_position_error(global_positions(files[m])[keys], global_positions(truth)[keys]) < 1e-2
    for m in METHODS:
        assert r["mean_cm"][m] == pytest.approx(sum(row["errors_cm"][m] for row in r["clips"]) / len(r["clips"]))


@needs_model
def test_cli_demo_prints_every_clip_and_the_mean(demo_run):
    folder, _, out = demo_run
    for p in SHIPPED_CLIPS:
        assert p.stem in out
    assert "mean over 3 clips" in out and "kinetween" in out and "interpolation" in out and " cm" in out
    assert "too short for a 2 s gap" in out  # the run clip has 34 frames at 15 fps
    kick = load_bvh(folder / "dataset-1_kick_normal_001_kinetween.bvh")
    assert kick.num_frames == 50 and kick.fps == 15
    assert load_bvh(folder / "stitch.bvh").fps == 30
    assert iio.improps(folder / "comparison.gif", index=None).shape[0] == 50
    assert (folder / "inbetween.gif").is_file() and (folder / "stitch.gif").is_file()


@needs_model
@pytest.mark.parametrize("key, tag", [("variants", ""), ("variants_noise1", "_noise1")])
def test_demo_variants_share_the_keys_and_differ_between_them(demo_run, key, tag):
    out, r, _ = demo_run
    v = r[key]
    assert v["clip"] == r["preview_clip"] and v["seeds"] == [0, 1, 2] and len(v["errors_cm"]) == 3
    row = next(row for row in r["clips"] if row["clip"] == v["clip"])
    plan = gap_plan(row["frames"], r["fps"])
    assert v["keys"] == variant_keys(plan) == list(range(10)) + [10 + plan["gap"]]
    truth = load_bvh(row["files"]["truth"])
    variants = [load_bvh(r["files"][f"variant_{s}{tag}"]) for s in v["seeds"]]
    g = [global_positions(m) for m in variants]
    for m, pos, e in zip(variants, g, v["errors_cm"]):
        assert m.num_frames == v["keys"][-1] + 1
        # Every variant passes the same keys, the real ones.
        assert mean_position_error(pos[v["keys"]], global_positions(truth)[v["keys"]]) < 1e-2
        assert gap_error_cm(m, truth.slice(0, m.num_frames), plan["gap"]) == pytest.approx(e, rel=1e-3, abs=1e-3)
    # The reported spread and the joint where they differ most are those of the written files.
    gap = slice(10, 10 + plan["gap"])
    pairs = [(a, b) for a in range(3) for b in range(a + 1, 3)]
    spread = np.mean([np.linalg.norm(g[a][gap] - g[b][gap], axis=-1).mean() for a, b in pairs])
    assert v["spread_cm"] == pytest.approx(spread, rel=1e-3)
    far = v["most_apart"]
    j = variants[0].skeleton.names.index(far["joint"])
    assert max(np.linalg.norm(g[a][far["frame"], j] - g[b][far["frame"], j]) for a, b in pairs) == pytest.approx(
        far["cm"], rel=1e-3)
    # Three samples, not one motion three times (the shipped d 192 model at the default temperature: 0.37 cm apart
    # on average, up to 2.3 cm; at noise scale 1 1.33 cm, up to 10.2 cm; the d 128 model, at 0.5: up to 19.8 cm). How
    # varied the samples are is measured by the benchmark's Multimodality (README "Results"), not pinned here.
    assert far["cm"] > 1 and spread > 0.1
    assert f"{key}.gif" in r["files"][f"{key}_gif"]
    assert f"({key}.gif)" in format_summary(r)


@needs_model
def test_the_demos_noise_scale_1_variants_are_further_apart_than_the_defaults(demo_run):
    _, r, _ = demo_run
    assert r["variants_noise1"]["spread_cm"] > 2 * r["variants"]["spread_cm"]
    assert r["variants_noise1"]["most_apart"]["cm"] > r["variants"]["most_apart"]["cm"]
