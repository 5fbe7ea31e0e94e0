"""The timing helpers of ``kinetween bench``: the machine a figure comes from (CPU, vector extensions, torch threads),
how busy other processes keep it, and the median of several timed runs."""

from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path

import torch


def machine_info() -> dict:
    """CPU model and the vector extensions that decide bf16 speed (AVX2-only CPUs emulate bf16 matmuls)."""
    try:
        info = dict(ln.split(":", 1) for ln in Path("/proc/cpuinfo").read_text().split("\n\n")[0].splitlines()
                    if ":" in ln)
        info = {k.strip(): v.strip() for k, v in info.items()}
    except OSError:
        info = {}
    isa = [f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if f in info.get("flags", "").split()]
    return {"cpu": info.get("model name") or platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "isa": isa, "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "python": platform.python_version(), "loadavg_start": list(os.getloadavg()), "busy_start": cpu_busy()}


def cpu_busy(interval: float = 1.0) -> float | None:
    """Fraction of all CPUs busy during ``interval`` while this process sleeps, i.e. used by other processes
    (the load average lags by minutes); None where /proc/stat is missing."""
    def sample():
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        return sum(fields), fields[3] + fields[4]  # total, idle + iowait

    try:
        (t0, i0), _ = sample(), time.sleep(interval)
        t1, i1 = sample()
    except (OSError, ValueError, IndexError):
        return None
    return 1.0 - (i1 - i0) / max(t1 - t0, 1)


def timed(fn, runs: int) -> dict[str, float]:
    """Median and best wall-clock seconds, and median CPU seconds of this process (less sensitive to other
    processes competing for the cores; on an idle machine the two agree)."""
    wall, cpu = [], []
    for _ in range(runs):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {"median": statistics.median(wall), "best": min(wall), "cpu": statistics.median(cpu), "runs": runs}
