"""``kinetween bench``: the library function in its smallest mode, the JSON it returns, and the CLI writing it."""

import json
import math

import pytest

from kinetween import bench
from kinetween.cli import main
from kinetween.errors import KinetweenError

# The start-up and server sections start processes and a server: timed for real in test_server_startup.py, and
# their wiring into run_bench checked below without starting anything.
MINIMAL = bench.BenchPlan(sections=("sampling", "training", "parse", "prepare"),
                          sample_models=("tiny",), samplers=("ddim",), steps=(5,), batches=(1,), bf16_models=(),
                          train_configs=("tiny",), train_dtypes=("fp32",), train_procs=(1,), train_batch={"tiny": 4},
                          train_steps=1, repeats=1, parse_mb=0.2, parse_runs=1,
                          cell_budget_s=600.0)  # always measured, never extrapolated: a loaded machine's slow warm-up
                                                # (first-call costs) once made the 5-step cell an estimate

SAMPLING_KEYS = {"model", "label", "params", "dtype", "batch", "sampler", "steps", "estimated", "seconds", "runs",
                 "gflop", "gflops"}
TRAINING_KEYS = {"config", "params", "dtype", "procs", "threads", "batch", "steps_per_s", "windows_per_s",
                 "warmup_only", "seconds_per_step", "runs", "gflop_per_step", "gflops"}


def _positive(row, keys):
    for k in keys:
        assert isinstance(row[k], (int, float)) and math.isfinite(row[k]) and row[k] > 0, (k, row[k])


def test_minimal_bench_returns_the_documented_figures_and_the_cli_writes_them(tmp_path, monkeypatch, capsys):
    lines = []
    result = bench.run_bench(MINIMAL, print_fn=lines.append)
    result = json.loads(json.dumps(result))  # JSON-ready: plain types only
    assert {"machine", "plan", "notes", "sampling", "training", "parse", "prepare", "seconds"} <= set(result)
    m = result["machine"]
    assert m["cpu"] and m["cpus"] >= 1 and m["torch_threads"] >= 1 and m["torch"]
    assert len(m["loadavg_start"]) == 3 and len(m["loadavg_end"]) == 3
    assert all(0 <= m[k] <= 1 for k in ("busy_start", "busy_end") if m[k] is not None)

    [s] = result["sampling"]
    assert set(s) == SAMPLING_KEYS
    assert (s["model"], s["sampler"], s["steps"], s["batch"], s["dtype"], s["estimated"]) == \
        ("tiny", "ddim", 5, 1, "fp32", False)
    _positive(s, ["params", "seconds", "runs", "gflop", "gflops"])
    assert s["gflops"] == pytest.approx(s["gflop"] / s["seconds"])

    [t] = result["training"]
    assert set(t) == TRAINING_KEYS
    assert (t["config"], t["procs"], t["batch"], t["runs"], t["warmup_only"]) == ("tiny", 1, 4, 1, False)
    _positive(t, ["params", "threads", "steps_per_s", "windows_per_s", "seconds_per_step", "gflop_per_step"])
    assert t["windows_per_s"] == pytest.approx(4 * t["steps_per_s"])

    p = result["parse"]
    _positive(p, ["file_mb", "frames", "joints", "kinetween_mb_s"])
    assert p["bvhio_mb_s"] is None or p["bvhio_mb_s"] > 0
    q = result["prepare"]
    assert q["files"] == 3
    _positive(q, ["minutes", "seconds", "seconds_per_minute"])
    assert any("sampling tiny" in ln for ln in lines)

    # The CLI prints the table and writes the same figures as JSON (run_bench itself is not run again).
    monkeypatch.setattr(bench, "run_bench", lambda plan, checkpoint=None, print_fn=None: result)
    out = tmp_path / "sub" / "bench.json"
    assert main(["bench", "--quick", "--json", str(out)]) == 0
    assert json.loads(out.read_text()) == result
    printed = capsys.readouterr().out
    assert "Sampling: seconds per 75-frame in-between" in printed and "windows/s" in printed
    assert "tiny (random weights)" in printed and "MB/s" in printed


def test_startup_and_server_sections_are_bench_servers_figures_for_the_plans_counts(monkeypatch):
    import dataclasses

    from kinetween import bench_server

    seen = {}
    monkeypatch.setattr(bench_server, "server_speed", lambda **kw: seen.update(server=kw) or {"round_trip_s": 0.05})
    monkeypatch.setattr(bench_server, "startup_speed", lambda **kw: seen.update(startup=kw) or {"help": {"best": 0.2}})
    plan = dataclasses.replace(MINIMAL, sections=("startup", "server"), server_requests=2, server_clients=(1, 2))
    result = bench.run_bench(plan)
    assert result["server"] == {"round_trip_s": 0.05} and result["startup"] == {"help": {"best": 0.2}}
    assert seen == {"server": {"requests": 2, "clients": (1, 2), "checkpoint": None}, "startup": {"runs": 1}}
    assert not {"sampling", "training", "parse", "prepare"} & set(result)  # only the sections asked for


@pytest.mark.parametrize("change, word", [({"samplers": ("euler",)}, "sampler"),
                                          ({"train_configs": ("huge",)}, "training config"),
                                          ({"steps": (0,)}, "step count"),
                                          ({"train_procs": (3,)}, "process count")])
def test_bad_plans_raise_kinetween_errors_naming_the_problem(change, word):
    import dataclasses

    with pytest.raises(KinetweenError, match=word):
        bench.run_bench(dataclasses.replace(MINIMAL, **change))


@pytest.mark.multiprocess
def test_two_process_training_cell_runs_under_torchrun():
    plan = bench.BenchPlan(sections=("training",), train_configs=("tiny",), train_dtypes=("fp32",), train_procs=(2,),
                           train_batch={"tiny": 4}, train_steps=1)
    report = bench.run_bench(plan)
    assert len(report["training"]) == 1, report.get("notes")  # a failed launch is a note, shown here
    [row] = report["training"]
    assert (row["procs"], row["threads"], row["batch"]) == (2, 1, 4) and row["steps_per_s"] > 0
