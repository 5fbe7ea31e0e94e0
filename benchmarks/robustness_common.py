"""The harness of benchmarks/robustness.py: the shared paths, one run of a CLI case in this process (a SIGALRM
counts a hang) or as a subprocess (its own peak RSS), the classification and tally of what each run did, and the
runners of the matrix (with the full-disk setups) and of its subprocess sample."""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import random
import resource
import signal
import stat
import subprocess
import sys
import time
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from kinetween.assets import SHIPPED_MODEL

REPO = Path(__file__).resolve().parents[1]
FIX = REPO / "tests" / "fixtures"
REAL = sorted((FIX / "real").glob("*.bvh"))
WALK = FIX / "real" / "dataset-1_walk_happy_002.bvh"
RUNCLIP = FIX / "real" / "dataset-2_run_active_001.bvh"
SHIPPED = SHIPPED_MODEL
SHARED = [REPO.parent / "shared" / "data" / "samples", REPO.parent / "shared" / "data" / "bandai_namco"]  # if beside the repo
GB = 1 << 30


class Hang(BaseException):
    pass


@contextlib.contextmanager
def alarm(seconds: float):
    def fire(*_):
        raise Hang()

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


# --- one run -----------------------------------------------------------------------------------------------

@dataclass
class Case:
    name: str
    argv: list
    inputs: list = field(default_factory=list)  # paths that must be unchanged
    expect: str = "error"  # "error", "ok" or "any"
    setup: object = None  # callable(out_dir) before the run
    subprocess_ok: bool = True
    env: dict | None = None


@dataclass
class Tally:
    runs: int = 0
    ok: int = 0
    clean: int = 0
    unclean: int = 0
    tracebacks: int = 0
    hangs: int = 0
    clobbered: int = 0
    left: int = 0
    unexpected_ok: int = 0
    slowest: tuple = (0.0, "")
    notes: list = field(default_factory=list)

    def note(self, what):
        if len(self.notes) < 40:
            self.notes.append(what)


def _identity(paths) -> dict:
    out = {}
    for p in paths:
        p = Path(p)
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            out[str(p)] = None
            continue
        digest = None
        if stat.S_ISREG(st.st_mode) and st.st_size < (1 << 20):
            digest = hashlib.sha256(p.read_bytes()).hexdigest()
        out[str(p)] = (st.st_ino, st.st_size, st.st_mtime_ns, stat.S_IMODE(st.st_mode), digest)
    return out


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip() and "%|" not in ln
            and "Warning" not in ln and not ln.startswith("  warnings.warn")]


def classify(rc, err: str, crashed: bool, hung: bool) -> str:
    if hung:
        return "hang"
    if crashed or "Traceback (most recent call last)" in err:
        return "traceback"
    if rc == 0:
        return "ok"
    lines = _error_lines(err)
    errors = [ln for ln in lines if ": error: " in ln]
    if rc in (1, 2) and len(errors) == 1 and errors[0] == lines[-1] and errors[0].startswith("kinetween"):
        return "clean"
    return "unclean"


def run_inprocess(case: Case, out: Path, timeout: float):
    from kinetween.cli import main

    argv = [str(a).replace("{out}", str(out)) for a in case.argv]
    o, e = io.StringIO(), io.StringIO()
    crashed = hung = False
    rc = None
    t0 = time.perf_counter()
    try:
        with alarm(timeout), contextlib.redirect_stdout(o), contextlib.redirect_stderr(e), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                rc = main(argv)
            except SystemExit as ex:
                rc = ex.code
    except Hang:
        hung = True
    except BaseException:  # noqa: BLE001 - that is what is counted
        crashed = True
        e.write(traceback.format_exc())
    return rc, o.getvalue(), e.getvalue(), crashed, hung, time.perf_counter() - t0


# The process's own peak: VmHWM (ru_maxrss would include the parent's size at fork, kept across exec on Linux).
_WRAPPER = ("import atexit, os, resource, sys\n"
            "def peak():\n"
            "    try:\n"
            "        return next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmHWM:'))\n"
            "    except (OSError, StopIteration):\n"
            "        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
            "atexit.register(lambda: open(os.environ['KT_RSS'], 'w').write(str(peak())))\n"
            "from kinetween.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")


def run_subprocess(case: Case, out: Path, timeout: float):
    argv = [str(a).replace("{out}", str(out)) for a in case.argv]
    rss_file = out.parent / f".rss-{out.name}"
    env = dict(os.environ, OMP_NUM_THREADS="1", KT_RSS=str(rss_file), **(case.env or {}))
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-c", _WRAPPER, *argv], capture_output=True, text=True, timeout=timeout,
                           env=env, cwd=out)
        rc, o, e, hung = p.returncode, p.stdout, p.stderr, False
    except subprocess.TimeoutExpired as ex:
        rc, o, e, hung = None, "", (ex.stderr or b"").decode() if isinstance(ex.stderr, bytes) else (ex.stderr or ""), True
    rss = float(rss_file.read_text()) / 1024 if rss_file.exists() else float("nan")
    rss_file.unlink(missing_ok=True)
    return rc, o, e, False, hung, time.perf_counter() - t0, rss


def account(t: Tally, case: Case, out: Path, before: dict, rc, err, crashed, hung, seconds, pre=()) -> str:
    kind = classify(rc, err, crashed, hung)
    t.runs += 1
    if seconds > t.slowest[0]:
        t.slowest = (seconds, case.name)
    if kind == "ok":
        t.ok += 1
        if case.expect == "error":
            t.unexpected_ok += 1
            t.note(f"succeeded, expected an error: {case.name}")
    elif kind == "clean":
        t.clean += 1
        left = [p.name for p in out.iterdir() if p.name not in pre] if out.is_dir() else []
        if left:
            t.left += 1
            t.note(f"left {left[:3]} after an error: {case.name}")
        if case.expect == "ok":
            t.note(f"failed, expected success: {case.name}: {_error_lines(err)[-1][:200]}")
    elif kind == "unclean":
        t.unclean += 1
        t.note(f"unclean error: {case.name}: {err.strip()[-300:]!r}")
    elif kind == "traceback":
        t.tracebacks += 1
        t.note(f"TRACEBACK: {case.name}: {err.strip().splitlines()[-1][:300] if err.strip() else '?'}")
    else:
        t.hangs += 1
        t.note(f"HANG: {case.name}")
    after = _identity(before)
    changed = [p for p in before if before[p] != after[p]]
    if changed:
        t.clobbered += 1
        t.note(f"CLOBBERED {changed}: {case.name}")
    return kind


FAST = ["--num-inference-steps", "2"]


@contextlib.contextmanager
def full_disk(case: Case, out: Path, tmpfs: Path | None):
    """Run the case's outputs onto a full disk: ``out`` is a small tmpfs (as root), else writes fail past 64 KB."""
    if case.setup.startswith("tmpfs"):
        size = case.setup.split(":")[1]
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(out)], check=True)
        try:
            yield
        finally:
            subprocess.run(["umount", "-l", str(out)], check=False)
    else:
        soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
        old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (64_000, hard))
        try:
            yield
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
            signal.signal(signal.SIGXFSZ, old)


def _prepare_case(case: Case, out: Path):
    """A fresh folder for one case, set up; (folder, identity of its inputs, names already in the folder)."""
    out.mkdir(parents=True)
    if callable(case.setup):
        case.setup(out)
    inputs = [Path(str(p).replace("{out}", str(out))) for p in case.inputs]
    return out, _identity(inputs), {p.name for p in out.iterdir()}


def run_matrix(cases: list[Case], root: Path, timeout: float, tmpfs_ok: bool, progress: bool) -> Tally:
    t = Tally()
    for i, case in enumerate(cases):
        out, before, pre = _prepare_case(case, root / "out" / f"{i:04d}")
        ctx = full_disk(case, out, tmpfs_ok) if isinstance(case.setup, str) else contextlib.nullcontext()
        with ctx:
            rc, o, e, crashed, hung, secs = run_inprocess(case, out, timeout)
            kind = account(t, case, out, before, rc, e, crashed, hung, secs, pre)
            if kind == "clean" and isinstance(case.setup, str) and "no space left" not in e:
                t.note(f"full disk reported otherwise: {case.name}: {_error_lines(e)[-1][:200]}")
            if kind == "ok" and isinstance(case.setup, str):
                t.note(f"full disk, yet succeeded: {case.name}")
        if progress and (i + 1) % 50 == 0:
            print(f"  matrix {i + 1}/{len(cases)}: ok {t.ok}, clean {t.clean}, tracebacks {t.tracebacks}, hangs "
                  f"{t.hangs}, clobbered {t.clobbered}, left {t.left}", file=sys.stderr, flush=True)
    return t


def run_subprocess_sample(cases: list[Case], root: Path, timeout: float, n: int, big: dict, seed: int):
    """n cases of the matrix again as processes, plus the large-input cases; (tally, max RSS MB, per-big RSS)."""
    rnd = random.Random(seed)
    eligible = [c for c in cases if c.subprocess_ok and not isinstance(c.setup, str)]
    sample = rnd.sample(eligible, min(n, len(eligible)))
    for name, p in big.items():
        if name.endswith(".bvh"):
            sample += [Case(f"big {name}: info", ["info", p], [p], expect="ok"),
                       Case(f"big {name}: convert bvh", ["convert", p, "{out}/o.bvh"], [p], expect="ok"),
                       Case(f"big {name}: convert glb", ["convert", p, "{out}/o.glb"], [p], expect="ok"),
                       Case(f"big {name}: convert --fps 45", ["convert", p, "{out}/o.bvh", "--fps", "45"], [p],
                            expect="any"),
                       Case(f"big {name}: render png", ["render", p, "--out", "{out}/o.png"], [p], expect="ok"),
                       Case(f"big {name}: inbetween", ["inbetween", "--clip", p, "--keyframes", "0,20", "--out",
                                                       "{out}/o.bvh", *FAST], [p], expect="ok"),
                       Case(f"big {name}: stitch", ["stitch", p, WALK, "--transition", "10", "--out", "{out}/s.bvh",
                                                    *FAST], [p], expect="any")]
        else:
            sample += [Case(f"big {name}: convert bvh", ["convert", p, "{out}/o.bvh"], [p], expect="ok"),
                       Case(f"big {name}: convert glb", ["convert", p, "{out}/o.glb"], [p], expect="ok")]
    t = Tally()
    peak, big_peaks = 0.0, {}
    for i, case in enumerate(sample):
        out, before, pre = _prepare_case(case, root / "sub" / f"{i:04d}")
        rc, o, e, crashed, hung, secs, rss = run_subprocess(case, out, timeout)
        account(t, case, out, before, rc, e, crashed, hung, secs, pre)
        if rss == rss:
            peak = max(peak, rss)
            if case.name.startswith("big"):
                big_peaks[case.name] = (rss, classify(rc, e, crashed, hung), secs)
    return t, peak, big_peaks
