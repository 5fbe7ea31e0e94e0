"""Hostile-user robustness (issue 17): a matrix of malformed files, bad arguments, faults and a full disk run through
the CLI, and a fuzz of every loader, counted.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/robustness.py [--fuzz 10000] [--subprocess 40] [--quick]

CLI matrix: every case is ``kinetween.cli.main(argv)`` in this process (fast; a SIGALRM after --timeout seconds
counts a hang), plus a seeded sample of the cases again as ``python -m kinetween`` subprocesses (tracebacks as
a user would see them, and each process's peak RSS, the large-input cases included). For each run: clean error
(exit 1/2 with exactly one ``... error: ...`` line on stderr and no traceback), success, traceback, hang; the
inputs' identity (inode, size, mtime, and content for small files) before and after (a change is a clobbered
input); and what an error left in the output folder (it must be empty).

Fuzz: --fuzz files split over the loaders (BVH 40 %, AMASS .npz 20 %, job lists 20 %, checkpoints 20 %), each a
seeded mutation of a valid file written to disk and read by the loader under a 5 s alarm: the loader's own
error (a KinetweenError), or a result that is valid (a finite motion that round-trips through save_bvh, a job
list, a model), else a traceback. Peak memory is this process's maximum RSS.

Exit status 0 only when tracebacks, hangs, clobbered inputs and files left behind are all 0 and every peak
memory figure for inputs under 100 MB is under 1 GB.

The parts: robustness_common.py (the harness), robustness_inputs.py (malformed files), robustness_cli.py (the CLI
matrix), robustness_faults.py (corrupt checkpoints, a full disk), robustness_fuzz.py (the loaders' fuzz).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


from robustness_cli import build_matrix
from robustness_common import REAL, rss_mb, run_matrix, run_subprocess_sample
from robustness_fuzz import fuzz
from robustness_inputs import build_inputs


def _can_mount(root: Path) -> bool:
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    probe = root / "mount_probe"
    probe.mkdir()
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(probe)], capture_output=True).returncode == 0
    if ok:
        subprocess.run(["umount", str(probe)], check=False)
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fuzz", type=int, default=10_000, help="fuzz files, over all loaders")
    ap.add_argument("--subprocess", type=int, default=40, help="matrix cases run again as processes")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds before a run counts as a hang")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="a few cases of each part (to try the script)")
    ap.add_argument("--no-big", action="store_true", help="skip the 95 MB inputs")
    ap.add_argument("--json", help="also write the figures here")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    t_start = time.time()
    root = Path(tempfile.mkdtemp(prefix="kinetween-robustness-"))
    try:
        print(f"building inputs in {root} ...", file=sys.stderr, flush=True)
        inputs = build_inputs(root)
        if args.no_big or args.quick:
            for p in inputs["big"].values():
                p.unlink()
            inputs["big"] = {}
        from kinetween.data.prepare import prepare

        dataset = root / "dataset"
        prepare(REAL, dataset, workers=1, progress=False, window=30)
        mountable = _can_mount(root)
        cases = build_matrix(root, inputs, dataset, mountable)
        rnd = random.Random(args.seed)
        if args.quick:
            cases = rnd.sample(cases, 40)
        print(f"matrix: {len(cases)} cases (full disk: {'a 64 KB / 1 MB tmpfs' if mountable else 'file size limit'})",
              file=sys.stderr, flush=True)
        t0 = time.time()
        mt = run_matrix(cases, root, args.timeout, mountable, progress=True)
        matrix_s = time.time() - t0
        rss_matrix = rss_mb()
        t0 = time.time()
        st, sub_peak, big_peaks = run_subprocess_sample(cases, root, max(args.timeout, 120.0),
                                                        4 if args.quick else args.subprocess, inputs["big"], args.seed)
        sub_s = time.time() - t0
        t0 = time.time()
        fz = fuzz(100 if args.quick else args.fuzz, root, args.seed, progress=True)
        fuzz_s = time.time() - t0
        rss_all = rss_mb()
    finally:
        if not args.keep:
            for p in sorted(root.glob("out/*")):
                if os.path.ismount(p):
                    subprocess.run(["umount", "-l", str(p)], check=False)
            shutil.rmtree(root, ignore_errors=True)

    total = mt.runs + st.runs
    print(f"\nCLI matrix: {total} invocations ({mt.runs} in-process in {matrix_s:.0f} s, {st.runs} as subprocesses in "
          f"{sub_s:.0f} s)")
    for label, t in (("in-process", mt), ("subprocess", st)):
        print(f"  {label:<11} succeeded {t.ok:>4} | clean errors {t.clean:>4} | unclean errors {t.unclean} | "
              f"tracebacks {t.tracebacks} | hangs {t.hangs} | files clobbered {t.clobbered} | outputs left after an "
              f"error {t.left} | slowest {t.slowest[0]:.1f} s ({t.slowest[1]})")
    print(f"  peak memory: in-process {rss_matrix:.0f} MB (whole matrix, one process); subprocesses max "
          f"{sub_peak:.0f} MB")
    for name, (rss, kind, secs) in sorted(big_peaks.items()):
        print(f"    {name}: {rss:.0f} MB peak RSS, {kind}, {secs:.1f} s")
    print(f"Fuzz: {sum(r['files'] for r in fz.values())} files in {fuzz_s:.0f} s")
    for kind, r in fz.items():
        print(f"  {kind:<10} {r['files']:>5} files | valid {r['valid']:>5} | clean errors {r['clean']:>5} | "
              f"tracebacks {r['tracebacks']} | hangs {r['hangs']} | slowest {r['max_s']:.2f} s")
    print(f"  peak memory (this process, matrix + fuzz): {rss_all:.0f} MB")
    notes = mt.notes + st.notes + [n for r in fz.values() for n in r["notes"]]
    if notes:
        print("notes:")
        for n in notes[:60]:
            print("  " + n)
    bad = (mt.tracebacks + st.tracebacks + mt.hangs + st.hangs + mt.clobbered + st.clobbered + mt.left + st.left
           + mt.unclean + st.unclean + sum(r["tracebacks"] + r["hangs"] for r in fz.values()))
    mem_ok = sub_peak < 1024 and all(rss < 1024 for rss, _, _ in big_peaks.values())
    print(f"total {time.time() - t_start:.0f} s; {'PASS' if bad == 0 and mem_ok else 'FAIL'}")
    if args.json:
        Path(args.json).write_text(json.dumps({"matrix": vars(mt), "subprocess": vars(st), "fuzz": fz,
                                               "rss_matrix_mb": rss_matrix, "rss_subprocess_mb": sub_peak,
                                               "big": big_peaks, "rss_all_mb": rss_all}, indent=1, default=str))
    return 0 if bad == 0 and mem_ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
