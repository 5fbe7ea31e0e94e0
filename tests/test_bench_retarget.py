"""``kinetween bench``'s retarget section (bench_retarget.py): an in-between on another rig against the same request
on the body, the stages alone, its report lines and its CLI option."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from kinetween import bench, bench_retarget
from kinetween.cli import main
from kinetween.data.bvh import load_bvh
from kinetween.data.retarget import detect_mapping
from kinetween.errors import KinetweenError
from test_retarget import FIXTURES, everything


def test_retarget_section_times_the_call_on_the_rig_and_on_the_body(model):
    clip = everything(load_bvh(FIXTURES / "dataset-1_kick_normal_001.bvh"))  # 179 frames at 15 fps
    r = json.loads(json.dumps(bench_retarget.retarget_speed(model, clip, "walk rig", repeats=1)))
    assert (r["clip"], r["joints"], r["keys"], r["length"], r["repeats"]) == \
        ("walk rig", clip.skeleton.num_joints, list(range(10)) + [74], 75, 1)
    for k in ("rig_first_ms", "rig_again_ms", "body_ms", "retarget_first_ms", "retarget_again_ms", "write_rig_ms",
              "write_body_ms"):
        assert math.isfinite(r[k]) and r[k] > 0, k
    assert r["overhead_first_pct"] == pytest.approx(100 * (r["rig_first_ms"] - r["body_ms"]) / r["body_ms"])
    assert r["stages_again_pct"] == pytest.approx(100 * r["retarget_again_ms"] / r["body_ms"])
    assert len(r["stages_ms"]) == 4 and set(r["stages_cpu_ms"]) == set(r["stages_ms"])
    first, kept = list(r["stages_ms"].values())[:2]
    assert r["retarget_first_ms"] - first == pytest.approx(r["retarget_again_ms"] - kept)
    lines = "\n".join(bench_retarget.format_lines({"retarget": r}))
    assert "Retargeting: one 75-frame in-between" in lines and "walk rig" in lines and "the first time" in lines


def test_without_the_shared_data_the_clip_is_the_sample_on_a_renamed_rig(monkeypatch):
    monkeypatch.setattr(bench_retarget, "SHARED_CLIP", bench_retarget.Path("no-such-rig") / "none.bvh")
    clip, label = bench_retarget.default_rig_clip()
    assert "renamed" in label and all(n.startswith("rig:") for n in clip.skeleton.names)
    assert dict(detect_mapping(clip.skeleton).body)["Hips"] == ("rig:Hips",)


def test_run_bench_has_the_section_and_the_cli_passes_the_rig_clip(model, monkeypatch, tmp_path):
    with pytest.raises(KinetweenError, match="retarget repeats"):
        bench.run_bench(bench.BenchPlan(sections=("retarget",), retarget_repeats=0))
    seen = {}
    monkeypatch.setattr(bench_retarget, "retarget_speed",
                        lambda m, clip, repeats: seen.update(clip=clip, repeats=repeats) or {"clip": clip})
    monkeypatch.setattr("kinetween.api.load_model", lambda checkpoint=None: model)
    result = bench.run_bench(bench.BenchPlan(sections=("retarget",), retarget_repeats=2, rig_clip="x.bvh"))
    assert result["retarget"] == {"clip": "x.bvh"} and seen == {"clip": "x.bvh", "repeats": 2}

    plans = []
    monkeypatch.setattr(bench, "run_bench", lambda plan, checkpoint=None, print_fn=None: plans.append(plan) or {})
    monkeypatch.setattr(bench, "format_report", lambda result: "report")
    assert main(["bench", "--quick", "--only", "retarget", "--rig-clip", str(tmp_path / "r.bvh")]) == 0
    assert plans[0].sections == ("retarget",) and plans[0].rig_clip == str(tmp_path / "r.bvh")
    assert plans[0] == dataclasses.replace(bench.QUICK, sections=("retarget",), rig_clip=str(tmp_path / "r.bvh"))
