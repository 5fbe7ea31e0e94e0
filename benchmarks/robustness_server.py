"""Hostile-client robustness of ``kinetween serve`` (issue 30): an upload fuzz through every clip endpoint, and the
request matrix of the issue's cases, counted.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/robustness_server.py [--fuzz 5000] [--seed 0] [--out FILE]

Fuzz: ``--fuzz`` BVH files, each a seeded mutation of a small valid clip (half ``robustness.mutate_bvh``, half
one to three values of its frames made hostile: NaN, inf, 1e308, beyond 1e7, denormals), sent to
``POST /api/clips``; every accepted one is then read through every endpoint that takes a clip (``GET
/api/clips/{id}`` at its own rate, at the model's and at 60 fps, its ``/bvh``, ``POST /api/convert`` to glTF,
``POST /api/inbetween`` with the model at one step, as a ``path_clip`` and with the interpolation baseline,
``POST /api/stitch``, ``POST /api/jobs`` and its result, ``DELETE``). Each answer is counted as 2xx / 4xx / 5xx;
a traceback is an exception the application raised (a 500 that no handler turned into a message) or a 4xx whose
body is not one ``{"error": "..."}`` line.

Matrix: the issue's requests (a clip at fps=10000, 10,000 frames x 5 samples at 270 fps, a 1,000-clip stitch, work
over the budget, a foreign Host, no token, a 1e308 translation, the job API's refusals, a body over the limit), each
with the status it must get. In-process (FastAPI's TestClient); the connection timeouts and the peak memory of a
server process are tests/test_server_conn.py's.

Exit status 0 only when there are no 5xx, no tracebacks and every matrix case got its status.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from collections import Counter
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "src"))

WALK_ID, RUN_ID, KICK_ID = "dataset-1_walk_happy_002", "dataset-2_run_active_001", "dataset-1_kick_normal_001"


def _is_message(r) -> bool:
    try:
        body = r.json()
    except ValueError:
        return False
    return isinstance(body, dict) and isinstance(body.get("error"), str) and "\n" not in body["error"] \
        and bool(body["error"])


class Tally:
    def __init__(self):
        self.codes = Counter()
        self.tracebacks = []

    def count(self, what: str, call):
        try:
            r = call()
        except Exception as err:  # noqa: BLE001 - what the application raised
            self.codes["5xx"] += 1
            self.tracebacks.append(f"{what}: {type(err).__name__}: {str(err)[:200]}")
            return None
        kind = f"{r.status_code // 100}xx"
        self.codes[kind] += 1
        if r.status_code >= 500 or (400 <= r.status_code < 500 and not _is_message(r)):
            self.tracebacks.append(f"{what}: {r.status_code} {r.text[:200]}")
        return r


HOSTILE = [b"nan", b"inf", b"-inf", b"1e308", b"-1e308", b"1e7", b"10000001", b"-3e7", b"1e-320", b"-0", b"1e300",
           b"123456789012", b"0", b"359.9999", b"-720"]


def mutate_values(seed: bytes, rnd: random.Random) -> bytes:
    """A file whose structure stays valid: one to three numbers of its MOTION section made hostile (non-finite,
    huge, tiny), the kind that passes a parser and fails later."""
    import re

    head, sep, body = seed.partition(b"MOTION")
    lines = body.split(b"\n")
    rows = [i for i, ln in enumerate(lines) if re.match(rb"\s*-?[0-9]", ln)]
    for _ in range(rnd.randint(1, 3)):
        if not rows:
            break
        i = rnd.choice(rows)
        values = lines[i].split()
        values[rnd.randrange(len(values))] = rnd.choice(HOSTILE)
        lines[i] = b" ".join(values)
    return head + sep + b"\n".join(lines)


def fuzz(client, n: int, seed: int, progress: bool = True) -> dict:
    import robustness

    rnd = random.Random(seed)
    seeds = robustness._bvh_seeds(rnd)
    uploads, t = Tally(), Tally()
    accepted = 0
    t0 = time.perf_counter()
    for i in range(n):
        seed_bytes = rnd.choice(seeds)
        data = mutate_values(seed_bytes, rnd) if rnd.random() < 0.5 else robustness.mutate_bvh(seed_bytes, rnd)
        text = data.decode("utf-8", errors="replace")
        r = uploads.count(f"upload {i}", lambda: client.post("/api/clips", json={"name": f"fuzz{i}.bvh", "bvh": text}))
        if r is None or r.status_code != 201:
            continue
        accepted += 1
        cid, frames = r.json()["id"], r.json()["frames"]
        last = max(1, min(frames - 1, 20))
        calls = {
            "get": lambda: client.get(f"/api/clips/{cid}"),
            "get fps 15": lambda: client.get(f"/api/clips/{cid}?fps=15"),
            "get fps 60": lambda: client.get(f"/api/clips/{cid}?fps=60&include_bvh=false"),
            "bvh": lambda: client.get(f"/api/clips/{cid}/bvh"),
            "convert": lambda: client.post("/api/convert", json={"clip": cid, "format": "gltf"}),
            "inbetween": lambda: client.post("/api/inbetween", json={"clip": cid, "keyframes": [0, last],
                                                                      "num_inference_steps": 1}),
            "interpolation": lambda: client.post("/api/inbetween", json={"clip": cid, "keyframes": [0, last],
                                                                          "method": "interpolation", "fps": 30}),
            "path_clip": lambda: client.post("/api/inbetween", json={"clip": WALK_ID, "keyframes": [0, 1],
                                                                      "length": 20, "path_clip": cid,
                                                                      "method": "interpolation"}),
            "stitch": lambda: client.post("/api/stitch", json={"clips": [{"clip": cid}, {"clip": cid}],
                                                                "transition": 5, "method": "interpolation"}),
        }
        for name, call in calls.items():
            t.count(f"{name} {i}", call)
        job = t.count(f"job {i}", lambda: client.post("/api/jobs", json={"kind": "inbetween", "request": {
            "clip": cid, "keyframes": [0, last], "method": "interpolation"}}))
        if job is not None and job.status_code == 202:
            jid = job.json()["id"]
            deadline = time.monotonic() + 30
            while client.get(f"/api/jobs/{jid}").json()["status"] in ("queued", "running") \
                    and time.monotonic() < deadline:
                time.sleep(0.01)
            t.count(f"job result {i}", lambda: client.get(f"/api/jobs/{jid}/result"))
            client.delete(f"/api/jobs/{jid}")
        t.count(f"delete {i}", lambda: client.delete(f"/api/clips/{cid}"))
        if progress and (i + 1) % 50 == 0:
            print(f"  fuzz {i + 1}/{n}: {accepted} accepted, {len(uploads.tracebacks) + len(t.tracebacks)} "
                  f"tracebacks, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return {"files": n, "accepted": accepted, "uploads": dict(uploads.codes), "clip_endpoints": dict(t.codes),
            "tracebacks": uploads.tracebacks + t.tracebacks, "seconds": round(time.perf_counter() - t0, 1)}


def matrix(client, model) -> list[dict]:
    from fastapi.testclient import TestClient

    from kinetween.server.app import create_app

    walk_text = (HERE.parent / "src" / "kinetween" / "assets" / "clips" / f"{WALK_ID}.bvh").read_text()
    head, _, body = walk_text.partition("MOTION\n")
    rows = body.splitlines()
    row = rows[5].split()
    row[0] = "1e308"
    huge = head + "MOTION\n" + "\n".join(rows[:5] + [" ".join(row)] + rows[6:]) + "\n"
    cases = [
        ("shipped clip at fps=10000", 413, lambda c: c.get(f"/api/clips/{KICK_ID}?fps=10000")),
        ("10,000 frames x 5 samples at 270 fps", 413, lambda c: c.post("/api/inbetween", json={
            "clip": WALK_ID, "keyframes": [0, 40], "length": 10000, "num_samples": 5, "fps": 270})),
        ("10,000 frames x 5 samples x 50 steps", 422, lambda c: c.post("/api/inbetween", json={
            "clip": WALK_ID, "keyframes": [0, 40], "length": 10000, "num_samples": 5, "num_inference_steps": 50,
            "include_positions": False, "include_bvh": False})),
        ("stitch of 1,000 clips", 422, lambda c: c.post("/api/stitch", json={
            "clips": [{"clip": WALK_ID}] * 1000, "transition": 10})),
        ("stitch of 100 clips at 100 steps", 422, lambda c: c.post("/api/stitch", json={
            "clips": [{"clip": WALK_ID}] * 100, "transition": 10, "num_inference_steps": 100})),
        ("Host: evil.example", 403, lambda c: c.get("/api/clips", headers={"Host": "evil.example"})),
        ("upload with a 1e308 translation", 400, lambda c: c.post("/api/clips", json={"bvh": huge})),
        ("in-between of that text", 400, lambda c: c.post("/api/inbetween", json={"motion": huge,
                                                                                   "keyframes": [0, 3]})),
        ("body over the upload limit", 413, lambda c: c.post("/api/clips", content=b"x" * ((16 << 20) + 1),
                                                              headers={"Content-Type": "application/json"})),
        ("job of an unknown kind", 422, lambda c: c.post("/api/jobs", json={"kind": "train", "request": {}})),
        ("job over the budget", 413, lambda c: c.post("/api/jobs", json={"kind": "inbetween", "request": {
            "clip": WALK_ID, "keyframes": [0, 40], "length": 10000, "num_samples": 5, "fps": 270}})),
        ("unknown job", 404, lambda c: c.get("/api/jobs/job-0")),
        ("cancel of an unknown job", 404, lambda c: c.delete("/api/jobs/job-0")),
        ("a clip at 60 fps", 200, lambda c: c.get(f"/api/clips/{KICK_ID}?fps=60&include_bvh=false")),
    ]
    out = []
    for name, want, call in cases:
        r = call(client)
        out.append({"case": name, "want": want, "got": r.status_code, "ok": r.status_code == want,
                    "message": r.json().get("error") if r.status_code >= 400 and _is_message(r) else None})
    with TestClient(create_app(model, hosts=("10.0.0.2",), token="t0ken"), base_url="http://10.0.0.2",
                    raise_server_exceptions=False) as c:
        for name, want, headers in (("no token, bound beyond localhost", 401, {}),
                                    ("the token", 200, {"X-Kinetween-Token": "t0ken"})):
            r = c.get("/api/health", headers=headers)
            out.append({"case": name, "want": want, "got": r.status_code, "ok": r.status_code == want,
                        "message": r.json().get("error") if r.status_code >= 400 else None})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fuzz", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)

    import torch
    from fastapi.testclient import TestClient

    from kinetween.api import load_model
    from kinetween.server.app import create_app

    torch.set_num_threads(1)
    model = load_model()
    with TestClient(create_app(model), raise_server_exceptions=True) as client:
        rows = matrix(client, model)
        fz = fuzz(client, args.fuzz, args.seed)
    result = {"matrix": rows, "fuzz": fz}
    for r in rows:
        print(f"{'ok ' if r['ok'] else 'BAD'} {r['case']}: {r['got']} (want {r['want']}) {r['message'] or ''}")
    print(f"fuzz: {fz['files']} files, {fz['accepted']} accepted; uploads {fz['uploads']}; clip endpoints "
          f"{fz['clip_endpoints']}; {len(fz['tracebacks'])} tracebacks; {fz['seconds']} s")
    for t in fz["tracebacks"][:20]:
        print("  traceback:", t)
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    bad = [r for r in rows if not r["ok"]]
    return 0 if not bad and not fz["tracebacks"] and not (fz["uploads"].get("5xx") or fz["clip_endpoints"].get("5xx")) \
        else 1


if __name__ == "__main__":
    sys.exit(main())
