"""The table ``kinetween bench`` prints: ``format_report`` turns ``run_bench``'s dict into it (the machine and its load,
then one block per section)."""

from __future__ import annotations


def _pct(x) -> str:
    return "?" if x is None else f"{x:.0%}"


def _fmt(x: float) -> str:
    return f"{x:.3g}" if x < 1000 else f"{x:.0f}"


def format_report(result: dict) -> str:
    m = result["machine"]
    lines = [f"kinetween bench on {m['cpu']} ({m['cpus']} CPUs, {' '.join(m['isa']) or 'no AVX2'}), torch "
             f"{m['torch']} with {m['torch_threads']} threads, Python {m['python']}; CPUs busy with other work "
             f"{_pct(m['busy_start'])} at the start, {_pct(m.get('busy_end'))} at the end (load average "
             f"{m['loadavg_start'][0]:.2f}, {m.get('loadavg_end', [0])[0]:.2f})"]
    rows = result.get("sampling")
    if rows:
        steps = sorted({r["steps"] for r in rows}, reverse=True)
        lines += ["", "Sampling: seconds per 75-frame in-between (median of up to "
                  f"{result['plan']['repeats']} runs; ~ = extrapolated from fewer steps), and GFLOP/s achieved",
                  f"{'model':34s}{'params':>8} {'dtype':6}{'batch':>6}  {'sampler':10}"
                  + "".join(f"{str(s) + ' st':>10}" for s in steps) + f"{'GFLOP/s':>9}"]
        groups = {}
        for r in rows:
            groups.setdefault((r["label"], r["dtype"], r["batch"], r["sampler"]), {})[r["steps"]] = r
        for (label, dtype, batch, sampler), cells in groups.items():
            measured = [c for c in cells.values() if not c["estimated"]]
            best = _fmt(max(measured, key=lambda c: c["steps"])["gflops"]) if measured else "-"
            text = "".join(f"{('~' if cells[s]['estimated'] else '') + _fmt(cells[s]['seconds']):>10}"
                           if s in cells else f"{'-':>10}" for s in steps)
            params = next(iter(cells.values()))["params"] / 1e6
            lines.append(f"{label:34s}{params:7.1f}M {dtype:6}{batch:>6}  {sampler:10}{text}{best:>9}")
    if result.get("training"):
        lines += ["", "Training: batch_losses + backward + AdamW (median of the timed steps after a warm-up; * = the "
                  "warm-up step alone, too slow to repeat; GFLOP = 3 x forward)",
                  f"{'config':8}{'params':>8}  {'dtype':6}{'procs':>6}{'threads':>8}{'batch':>6}{'steps/s':>9}"
                  f"{'windows/s':>11}{'GFLOP/step':>12}{'GFLOP/s':>9}"]
        for r in result["training"]:
            lines.append(f"{r['config']:8}{r['params'] / 1e6:7.2f}M  {r['dtype']:6}{r['procs']:>6}{r['threads']:>8}"
                         f"{r['batch']:>6}{('*' if r['warmup_only'] else '') + _fmt(r['steps_per_s']):>9}"
                         f"{_fmt(r['windows_per_s']):>11}"
                         f"{_fmt(r['gflop_per_step']):>12}{_fmt(r['gflops']):>9}")
    p = result.get("parse")
    if p:
        theirs = (f", bvhio readAsBvh {p['bvhio_mb_s']:.1f} MB/s ({p['ratio']:.1f}x slower)" if p["bvhio_mb_s"]
                  else ", bvhio: not installed")
        lines += ["", f"BVH parse of {p['file_mb']:.2f} MB ({p['frames']} frames, {p['joints']} joints), median of "
                  f"{p['runs']}: kinetween load_bvh {p['kinetween_mb_s']:.1f} MB/s{theirs}"]
    q = result.get("prepare")
    if q:
        lines.append(f"prepare (1 worker) on the {q['files']} shipped clips, {q['minutes']:.2f} min of motion: "
                     f"{q['seconds']:.2f} s, i.e. {q['seconds_per_minute']:.2f} s per minute of motion")
    from kinetween.bench_retarget import format_lines as retarget_lines
    from kinetween.bench_server import format_lines

    lines += format_lines(result)
    lines += retarget_lines(result)
    lines += [""] + [f"note: {n}" for n in result["notes"]] + [f"bench took {result['seconds']:.0f} s"]
    return "\n".join(lines)
