"""Write an ``evaluate`` result: ``write_json`` (the numbers) and ``write_report`` (Markdown tables and PNG plots).

The report beside ``REPORT.md`` holds ``REPORT_transitions.png`` (each metric against the transition length, per
method) and ``REPORT_example_<i>.png`` (generated motions as strips beside the truth and the interpolation).
Every file is written atomically.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from kinetween.fileio import write_bytes_atomic, write_text_atomic

__all__ = ["write_json", "write_report", "format_report", "format_summary", "write_stitching_report"]

METHOD_LABELS = {"zero_velocity": "Zero-Velocity", "interpolation": "Interpolation", "model": "Model",
                 "model_best_of_n": "Model (best of N)", "model_blend2": "Model, 2-frame blend", "real": "Real"}


def write_json(result: dict, path, include_examples: bool = False) -> None:
    """Write ``result`` as strict JSON (non-finite numbers are already None); the example motions are left out
    unless ``include_examples`` (they are large and only feed the report's pictures)."""
    out = {k: v for k, v in result.items() if include_examples or k != "examples"}
    text = json.dumps(out, indent=1, allow_nan=False)
    write_text_atomic(path, text + "\n")


def _f(x, digits: int = 3) -> str:
    if x is None:
        return "–"
    if isinstance(x, dict):
        if x.get("mean") is None:
            return "–"
        half = x.get("ci95")
        return f"{x['mean']:.{digits}f}" + (f" ± {half:.{digits}f}" if half is not None else "")
    return f"{x:.{digits}g}" if abs(x) < 1e-3 and x != 0 else f"{x:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(r) + " |" for r in rows] + [""])


def _inbetweening(res: dict) -> list[str]:
    bench = res["inbetweening"]
    Ts = [str(t) for t in res["config"]["transitions"]]
    interp = bench.get("interpolation", {})
    lines = ["## In-betweening (LaFAN1 protocol)", "",
             f"{res['config']['context_frames']} context frames + 1 target frame at {res['config']['fps']:g} fps, "
             f"{res['config']['benchmark_windows']} test windows; only the transition frames are scored. "
             f"L2P is z-scored with the position statistics of {res['config']['position_stats']}. "
             "MPE: mean joint position error in the data's units (cm), every axis alike. "
             "In brackets: the ratio to interpolation on the same windows (below 1 is better).", ""]
    metrics = [m for m in ("l2q", "l2p", "npss", "mpe") if all(m in by_t[t] for by_t in bench.values() for t in Ts)]
    header = ["method"] + [f"{m.upper()} @{t}" for m in metrics for t in Ts]
    rows = []
    for method, by_t in bench.items():
        row = ["Model (mean of N)" if method == "model" else METHOD_LABELS.get(method, method)]
        for metric in metrics:
            for t in Ts:
                v, base = by_t[t][metric], interp.get(t, {}).get(metric)
                ratio = f" ({v / base:.2f}×)" if base and method != "interpolation" else ""
                row.append(_f(v, 4 if metric == "npss" else 2 if metric == "mpe" else 3) + ratio)
        rows.append(row)
    return lines + _table(header, rows)


def _distribution(res: dict) -> list[str]:
    dist = res["distribution"]
    lines = ["## Distribution (the paper's table 1 format)", ""]
    if "skipped" in dist:
        return lines + [f"Skipped: {dist['skipped']}.", ""]
    sz = dist["sizes"]
    lines += [f"Embeddings of the evaluator's motion autoencoder; {sz['real_windows']} real test windows, split at "
              f"random into halves A and B of {sz['half']} in each repeat; FID of the motions generated from A's key "
              "poses against B (Real: A itself against B, a perfect generator's score); Diversity over 300 pairs; "
              f"Multimodality over {sz['samples_per_condition']} samples of {sz['mm_conditions']} conditions; "
              f"mean ± 95% interval over {sz['repeats']} repeats. |c| = number of random key poses.", ""]
    rows = [["Real", "–", _f(dist["real"]["fid"]), _f(dist["real"]["diversity"]), "–"]]
    for method in ("interpolation", "model"):
        for k, d in sorted(dist.get(method, {}).items(), key=lambda kv: -int(kv[0])):
            rows.append([METHOD_LABELS.get(method, method), k, _f(d["fid"]), _f(d["diversity"]),
                         _f(d["multimodality"])])
    return lines + _table(["method", "key poses \\|c\\|", "FID ↓", "Diversity →", "Multimodality ↑"], rows)


def _physical(res: dict) -> list[str]:
    ph = res["physical"]
    lines = ["## Physical measures", ""]
    if "keyframe_error_m" in ph:
        d = ph["keyframe_error_m"]["model"]
        lines += ["Keyframe error of the model (m, mean joint distance at the key frames, before the final "
                  "overwrite):", ""] + _table(list(d), [[_f(v, 4) for v in d.values()]])
    if "velocity_pop_mps" in ph:
        pop = ph["velocity_pop_mps"]
        ks = sorted({k for d in pop.values() for k in d}, key=int)
        lines += ["Velocity pop at the key frames after the overwrite (m/s; Real: the same frames of the real "
                  "motion):", ""]
        lines += _table(["method"] + [f"\\|c\\| = {k}" for k in ks],
                        [[METHOD_LABELS.get(m, m)] + [_f(d.get(k)) for k in ks] for m, d in pop.items()])
    if "foot_skating" in ph:
        fs = ph["foot_skating"]
        rows = [["Real", "–", _f(fs["real"]["ratio"]), _f(fs["real"]["ratio_avg5"])]]
        for m, d in fs.items():
            if m != "real":
                rows += [[METHOD_LABELS.get(m, m), k, _f(v["ratio"]), _f(v["ratio_avg5"])] for k, v in d.items()]
        lines += ["Foot skating ratio (GMD: foot below 5 cm in two frames moving faster than 0.5 m/s):", ""]
        lines += _table(["method", "key poses \\|c\\|", "ratio", "ratio (5-frame average)"], rows)
    if "seam_jerk" in ph:
        sj = ph["seam_jerk"]
        lines += [f"Jerk around synthetic stitches (first and last {res['config']['context_frames']} frames of "
                  f"{sj['windows']} windows as keys; seams at frames {sj['seams']}):", ""]
        lines += _table(["method", "peak jerk (m/s³)", "area under jerk (m/s²)"],
                        [[METHOD_LABELS.get(m, m), _f(d["peak"], 1), _f(d["area"], 2)] for m, d in sj.items()
                         if isinstance(d, dict)])
    return lines


def _stitching(res: dict) -> list[str]:
    """The stitching benchmark's section (evaluation/stitching.py), when ``evaluate`` ran it."""
    if "stitching" not in res:
        return []
    from kinetween.evaluation.stitching import format_section

    return format_section(res["stitching"])


def write_stitching_report(stitching: dict, path_md) -> Path:
    """The stitching benchmark alone (``kinetween evaluate --stitching --report OUT.md``) as Markdown."""
    from kinetween.evaluation.stitching import format_section

    c = stitching["config"]
    head = ["# kinetween stitching benchmark", "",
            f"- data: `{c['data']}`, {c['split']} split, {c['fps']:g} fps; sampler {c['sampler']}, "
            f"{c['num_inference_steps']} steps, noise scale {c.get('noise_scale', 1.0)}; {c['total_seconds']:.0f} s", ""]
    path_md = Path(path_md)
    path_md.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path_md, "\n".join(head + format_section(stitching)))
    return path_md


def _describe(info: dict) -> str:
    keys = ("step", "parameters", "best_val", "train_seconds")
    return ", ".join(f"{k} {info[k]:.4g}" if isinstance(info[k], float) else f"{k} {info[k]}" for k in keys
                     if k in info) or "a checkpoint"


def format_report(result: dict, images: list[str] = ()) -> str:
    cfg = result["config"]
    model = cfg.get("model")
    head = ["# kinetween evaluation", "",
            f"- data: `{cfg['data']}` ({cfg['source']}), {cfg['fps']:g} fps, {cfg['window']}-frame windows",
            f"- model: {'none (baselines only)' if model is None else _describe(model.get('info') or {})}",
            f"- sampling: {cfg['sampler']}, {cfg['num_inference_steps']} steps, eta {cfg['eta']}, "
            f"noise scale {cfg.get('noise_scale', 1.0)}, blend {cfg['blend_frames']}, "
            f"N = {cfg['samples']} samples, seed {cfg['seed']}{', quick' if cfg['quick'] else ''}",
            f"- evaluator: {cfg['evaluator']['path'] if cfg.get('evaluator') else 'none'}",
            f"- time: {cfg['seconds']['total']:.1f} s", ""]
    body = _inbetweening(result) + _distribution(result) + _physical(result) + _stitching(result)
    pics = ["## Figures", ""] + [f"![{Path(p).stem}]({Path(p).name})" for p in images] + [""] if images else []
    return "\n".join(head + body + pics)


def format_summary(result: dict) -> str:
    """A few lines for the terminal: L2P per method and transition length, with the ratio to interpolation."""
    bench, Ts = result["inbetweening"], [str(t) for t in result["config"]["transitions"]]
    interp = bench["interpolation"]
    lines = [f"L2P at transition lengths {', '.join(Ts)} ({result['config']['benchmark_windows']} windows, "
             f"{result['config']['seconds']['total']:.0f} s):"]
    for method, by_t in bench.items():
        cells = [f"{by_t[t]['l2p']:.3f} ({by_t[t]['l2p'] / interp[t]['l2p']:.2f}x)" for t in Ts]
        lines.append(f"  {METHOD_LABELS.get(method, method):<20}" + "  ".join(cells))
    st = result.get("stitching") or {}
    if "methods" in st and "model" in st["methods"]:
        lines.append("Stitching (seams within the clips' own hips-speed change / 1.5x their acceleration): " + ", ".join(
            f"{float(s):g} s {d['hips_jump_within_own']:.0%} / {d['acc_within_1.5x_own']:.0%}"
            for s, d in st["methods"]["model"].items()))
    dist = result["distribution"]
    if "real" in dist:
        lines.append(f"FID real {_f(dist['real']['fid'])}" + "".join(
            f", model |c|={k} {_f(d['fid'])}" for k, d in dist.get("model", {}).items()))
    return "\n".join(lines)


def _save_figure(fig: Figure, path: Path) -> None:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    write_bytes_atomic(path, buf.getvalue())


def _transition_plot(result: dict, path: Path) -> None:
    bench, Ts = result["inbetweening"], result["config"]["transitions"]
    fig = Figure(figsize=(12, 3.6))
    for i, metric in enumerate(("l2q", "l2p", "npss")):
        ax = fig.add_subplot(1, 3, i + 1)
        for method, by_t in bench.items():
            ax.plot(Ts, [by_t[str(t)][metric] for t in Ts], marker="o", label=METHOD_LABELS.get(method, method))
        ax.set_xlabel("transition length (frames)")
        ax.set_title(metric.upper())
        ax.set_xticks(Ts)
        ax.grid(alpha=0.3)
    fig.axes[0].legend(fontsize=8)
    fig.tight_layout()
    _save_figure(fig, path)


def _example_strips(result: dict, stem: Path) -> list[Path]:
    from kinetween.data.skeleton import skeleton_from_json
    from kinetween.data.features import FeatureLayout, features_to_motion
    from kinetween.render import render_comparison

    ex = result.get("examples") or {}
    if not ex.get("items"):
        return []
    skeleton, layout = skeleton_from_json(ex["skeleton"]), FeatureLayout.from_json(ex["layout"])
    paths = []
    for i, item in enumerate(ex["items"]):
        order = [k for k in ("truth", "interpolation", "model", "zero_velocity") if k in item["motions"]]
        order = [k for k in order if k != "zero_velocity"] or order
        motions = [features_to_motion(np.asarray(item["motions"][k]), layout, skeleton, ex["fps"]) for k in order]
        path = stem.with_name(f"{stem.name}_example_{i}.png")
        labels = ["Model (sample 1)" if k == "model" else METHOD_LABELS.get(k, k) for k in order]
        render_comparison(motions, labels, path,
                          highlight=item["keyframes"])
        paths.append(path)
    return paths


def write_report(result: dict, path_md) -> list[Path]:
    """Write the Markdown report and its PNGs beside it; returns the paths written (the .md last)."""
    path_md = Path(path_md)
    path_md.parent.mkdir(parents=True, exist_ok=True)
    stem = path_md.with_suffix("")
    images = [stem.with_name(f"{stem.name}_transitions.png")]
    _transition_plot(result, images[0])
    images += _example_strips(result, stem)
    text = format_report(result, [str(p) for p in images])
    write_text_atomic(path_md, text)
    return images + [path_md]
