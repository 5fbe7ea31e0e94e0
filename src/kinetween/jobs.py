"""The job lists of ``kinetween inbetween --jobs``: a JSON list of in-betweening requests, every job checked
before any runs, each made into the ``InbetweenRequest`` every entry point builds (``api.run_inbetween``)."""

from __future__ import annotations

import json
import re

from kinetween.checks import check_motion_path
from kinetween.config import MAX_JOBS, MAX_OUTPUT_FRAMES, MAX_SEED, SampleConfig
from kinetween.diffusion.keyframes import frame_list
from kinetween.errors import KeyframeError, KinetweenError, quote
from kinetween.fileio import MAX_JSON_BYTES, check_outputs, json_depth_ok, read_bytes_limited
from kinetween.request import InbetweenRequest

JOB_KEYS = ("clip", "start_frame", "keyframes", "poses", "at", "out", "length", "seed", "joints", "path", "path_from",
            "fix_feet", "map", "reference_frame")


def read_jobs(path) -> list[dict]:
    """A JSON job list for ``kinetween inbetween --jobs``: every job checked (keys, types, ranges, one source, an
    output kinetween can write, no output twice, no output that is an input) before any runs. Raises
    KinetweenError naming the file and the job."""
    try:
        raw = read_bytes_limited(path, MAX_JSON_BYTES, "job list")
        text = raw.decode("utf-8")
    except OSError as err:
        raise KinetweenError(f"{path}: cannot read the job list ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise KinetweenError(f"{path}: not a JSON job list (not UTF-8 text: byte {err.start})") from None
    if not json_depth_ok(text):
        raise KinetweenError(f"{path}: not a job list (JSON nested too deeply)")
    try:
        jobs = json.loads(text)
    except (RecursionError, ValueError) as err:
        raise KinetweenError(f"{path}: not a JSON job list ({str(err)[:200]})") from None
    if not isinstance(jobs, list) or not all(isinstance(j, dict) for j in jobs):
        raise KinetweenError(f"{path}: expected a JSON list of objects")
    if not jobs:
        raise KinetweenError(f"{path}: the job list is empty")
    if len(jobs) > MAX_JOBS:
        raise KinetweenError(f"{path}: {len(jobs)} jobs, more than {MAX_JOBS} in one list")
    for i, job in enumerate(jobs, start=1):
        _check_job(job, f"{path}: job {i}")
    inputs = [j.get(k) for j in jobs for k in ("clip", "poses", "path", "path_from", "map") if j.get(k)]
    check_outputs([j["out"] for j in jobs], inputs + [path], "out")
    return jobs


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check_job(job: dict, where: str) -> None:
    """One job's keys, types, ranges, source and output (KinetweenError starting with ``where``)."""
    unknown = sorted(set(job) - set(JOB_KEYS))
    if unknown:
        raise KinetweenError(f"{where}: unknown key(s) {', '.join(quote(u) for u in unknown[:5])}; expected "
                             f"{', '.join(JOB_KEYS)}")
    for key in ("clip", "poses", "out", "path", "path_from", "map"):
        if job.get(key) is not None and (not isinstance(job[key], str) or not job[key].strip()
                                         or "\0" in job[key]):
            raise KinetweenError(f"{where}: {key} must be a path, got {quote(job[key])}")
    if job.get("path") is not None and job.get("path_from") is not None:
        raise KinetweenError(f"{where}: give path or path_from, not both")
    if job.get("fix_feet") is not None and not isinstance(job["fix_feet"], bool):
        raise KinetweenError(f"{where}: fix_feet must be true or false, got {quote(json.dumps(job['fix_feet']))}")
    if job.get("joints") is not None:
        try:
            job_joints(job)
        except KeyframeError as err:
            raise KinetweenError(f"{where}: {err}") from None
    if (job.get("clip") is None) == (job.get("poses") is None):
        raise KinetweenError(f"{where}: give exactly one of clip (with keyframes) or poses (with at)")
    need, other = ("keyframes", "at") if job.get("clip") is not None else ("at", "keyframes")
    if job.get(need) is None:
        raise KinetweenError(f"{where}: {need} is required with {'clip' if need == 'keyframes' else 'poses'}")
    if job.get(other) is not None or (need == "at" and job.get("start_frame") is not None):
        extra = other if job.get(other) is not None else "start_frame"
        raise KinetweenError(f"{where}: {extra} does not go with {'clip' if need == 'keyframes' else 'poses'}")
    for key, lo, hi in (("start_frame", 0, None), ("length", 1, MAX_OUTPUT_FRAMES), ("seed", 0, MAX_SEED),
                         ("reference_frame", 0, None)):
        v = job.get(key)
        if v is None:
            continue
        if not _is_int(v):
            raise KinetweenError(f"{where}: {key} must be an integer, got {quote(json.dumps(v))}")
        if v < lo or (hi is not None and v > hi):
            raise KinetweenError(f"{where}: {key} must be {f'from {lo} to {hi}' if hi else f'>= {lo}'}, got {v}")
    v = job[need]
    if not isinstance(v, str) and not (isinstance(v, list) and v and all(_is_int(f) for f in v)):
        raise KinetweenError(f"{where}: {need} must be a frame list like \"0-9,40\" or a non-empty list of "
                             f"integers, got {quote(json.dumps(v))}")
    try:
        frames = frame_list(v, need)
    except KeyframeError as err:
        raise KinetweenError(f"{where}: {err}") from None
    if len(set(frames)) != len(frames):
        raise KinetweenError(f"{where}: {need}: a frame is given twice")
    if not job.get("out"):
        raise KinetweenError(f"{where}: out is required")
    try:
        check_motion_path(job["out"], "out")
    except KinetweenError as err:
        raise KinetweenError(f"{where}: {err}") from None


def job_joints(job: dict) -> dict[int, str] | None:
    """A job's ``joints``: "40:legs,root;45:arms" or {"40": "legs,root" | ["legs", "root"]} -> {frame: groups}.
    Group names are checked against the skeleton when the job runs."""
    from kinetween.sampling.constraints import parse_joints_spec

    v = job.get("joints")
    if v is None:
        return None
    if isinstance(v, str):
        return parse_joints_spec(v, "joints")
    if not isinstance(v, dict) or not v:
        raise KeyframeError("joints: expected \"FRAME:GROUPS;...\" or an object {\"FRAME\": \"GROUPS\" or [GROUPS]}", param="joints")
    out = {}
    for k, g in v.items():
        if not re.fullmatch(r"\d{1,7}", str(k)):
            raise KeyframeError(f"joints: {quote(k)} is not a frame number", param="joints")
        if isinstance(g, list) and g and all(isinstance(x, str) for x in g):
            g = ",".join(g)
        if not isinstance(g, str) or not g.strip():
            raise KeyframeError(f"joints: frame {k}: expected group names, got {quote(json.dumps(g))}", param="joints")
        out[int(k)] = g
    return out


def job_request(job: dict, *, number: int, length: int | None = None, seed: int = 0, num_samples: int = 1,
                config: SampleConfig = SampleConfig(), method: str = "model", fix_feet: bool = False,
                path_facing: bool = True, fps: float | None = None, map=None,
                reference_frame: int | None = None) -> InbetweenRequest:
    """Job ``number`` (from 1) of a list ``read_jobs`` checked -> its request; ``length``, ``seed`` and
    ``fix_feet``, ``map`` and ``reference_frame`` are defaults a job may override, the other settings (the command line's) apply to every job."""
    poses = job.get("poses") is not None
    return InbetweenRequest(
        clip=job.get("clip"), keyframes=None if poses else job["keyframes"], start_frame=job.get("start_frame") or 0,
        poses=job.get("poses"), at=job["at"] if poses else None,
        length=job["length"] if job.get("length") is not None else length,
        seed=job["seed"] if job.get("seed") is not None else seed, num_samples=num_samples, config=config,
        method=method, joints=job_joints(job), path=job.get("path"), path_from=job.get("path_from"),
        path_facing=path_facing, fix_feet=job["fix_feet"] if job.get("fix_feet") is not None else fix_feet,
        map=job["map"] if job.get("map") is not None else map,
        reference_frame=job["reference_frame"] if job.get("reference_frame") is not None else reference_frame, fps=fps, out=job["out"],
        label=f"job {number}")
