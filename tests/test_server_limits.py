"""What one request may cost and who may ask (``server/limits.py``), the job API (``server/jobs.py``), and uploads
checked as strictly as key poses, in-process (FastAPI's TestClient). Over real sockets: test_server_conn.py."""

from __future__ import annotations

import time

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402

from kinetween.data.bvh import load_bvh  # noqa: E402
from kinetween.server import limits  # noqa: E402
from kinetween.server.app import create_app  # noqa: E402
from kinetween.server.clips import SHIPPED_CLIPS  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")
WALK, KICK = "dataset-1_walk_happy_002", "dataset-1_kick_normal_001"


def refused(client, method, path, status, **kw) -> str:
    r = client.request(method, path, **kw)
    assert r.status_code == status, r.text
    message = r.json()["error"]
    assert isinstance(message, str) and message and "\n" not in message
    return message


def wait_status(client, job_id, statuses, timeout=120.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        state = client.get(f"/api/jobs/{job_id}").json()
        if state["status"] in statuses:
            return state
        time.sleep(0.02)
    raise AssertionError(f"{job_id} not {statuses} within {timeout} s: {state}")


# --- the budget ----------------------------------------------------------------------------------------------

def test_response_budget_refuses_before_any_work(client):
    """The issue's cases: a shipped clip at fps=10000 (216 MB of JSON), length 10000 x 5 samples at fps 270."""
    message = refused(client, "GET", f"/api/clips/{KICK}?fps=10000", 413)
    assert f"{limits.MAX_RESPONSE_JOINT_FRAMES:,}" in message and "joint frames" in message
    t0 = time.perf_counter()
    message = refused(client, "POST", "/api/inbetween", 413, json={
        "clip": WALK, "keyframes": [0, 40], "length": 10000, "num_samples": 5, "fps": 270})
    assert time.perf_counter() - t0 < 5 and "5 x 179,983 frames x 22 joints" in message
    ok = client.get(f"/api/clips/{KICK}?fps=60&include_bvh=false")
    assert ok.status_code == 200 and ok.json()["motion"]["frames"] > 0
    v = client.get("/api/version").json()["limits"]
    assert (v["max_response_joint_frames"], v["max_work"], v["max_stitch_clips"]) == \
        (limits.MAX_RESPONSE_JOINT_FRAMES, limits.MAX_WORK, limits.MAX_STITCH_CLIPS)


def test_work_budget_and_stitch_clips(client):
    body = {"clip": WALK, "keyframes": [0, 40], "length": 10000, "num_samples": 5, "num_inference_steps": 50,
            "include_positions": False, "include_bvh": False}
    message = refused(client, "POST", "/api/inbetween", 422, json=body)
    assert "167 windows x 50 steps x 5 samples = 41,750 window steps" in message and f"{limits.MAX_WORK:,}" in message
    clips = [{"clip": WALK}] * 1000  # the 50 KB body that held the model 6 minutes
    t0 = time.perf_counter()
    message = refused(client, "POST", "/api/stitch", 422, json={"clips": clips, "transition": 10})
    assert time.perf_counter() - t0 < 5 and "1000 clips" in message and str(limits.MAX_STITCH_CLIPS) in message
    body = {"clips": [{"clip": WALK}] * 100, "transition": 10, "num_inference_steps": 100}
    assert "99 transitions" in refused(client, "POST", "/api/stitch", 422, json=body)
    assert client.get("/api/health").json()["requests"] == 0  # nothing ran


# --- the job API ---------------------------------------------------------------------------------------------

def test_job_result_is_the_synchronous_answer(client):
    body = {"clip": WALK, "keyframes": [0, 20], "seed": 3, "num_samples": 2}
    sync = client.post("/api/inbetween", json=body)
    assert sync.status_code == 200
    r = client.post("/api/jobs", json={"kind": "inbetween", "request": body})
    assert r.status_code == 202 and set(r.json()) == {"id", "status", "position"}
    assert r.json()["status"] == "queued" and r.json()["position"] == 0
    job = r.json()["id"]
    state = wait_status(client, job, ("done", "failed"))
    assert state == {"id": job, "kind": "inbetween", "status": "done", "position": 0, "done": 5, "total": 5,
                     "error": None}
    result = client.get(f"/api/jobs/{job}/result")
    assert result.status_code == 200
    a, b = sync.json(), result.json()
    a.pop("seconds"), b.pop("seconds")
    assert a == b
    stitch = {"clips": [{"clip": WALK}, {"clip": "dataset-2_run_active_001"}], "transition": 10, "seed": 1}
    job = client.post("/api/jobs", json={"kind": "stitch", "request": stitch}).json()["id"]
    assert wait_status(client, job, ("done", "failed"))["status"] == "done"
    a, b = client.post("/api/stitch", json=stitch).json(), client.get(f"/api/jobs/{job}/result").json()
    a.pop("seconds"), b.pop("seconds")
    assert a == b
    assert client.delete(f"/api/jobs/{job}").json()["status"] == "done"  # a finished job is forgotten
    assert "no job with id" in refused(client, "GET", f"/api/jobs/{job}", 404)


def test_job_requests_refused_as_the_synchronous_ones(client):
    for body, status in (({"clip": WALK, "keyframes": [0, 40], "length": 10000, "num_samples": 5, "fps": 270}, 413),
                         ({"clip": WALK, "keyframes": [0, 40], "num_samples": "5"}, 422),
                         ({"clip": "nope", "keyframes": [0, 40]}, 404),
                         ({"clip": WALK, "keyframes": [0, 40], "joints": "40:lgs"}, 400)):
        sync = refused(client, "POST", "/api/inbetween", status, json=body)
        assert refused(client, "POST", "/api/jobs", status, json={"kind": "inbetween", "request": body}) == sync
    assert refused(client, "POST", "/api/jobs", 422, json={"kind": "train", "request": {}}).startswith("kind:")
    assert "no job with id" in refused(client, "GET", "/api/jobs/job-0", 404)
    assert "no job with id" in refused(client, "DELETE", "/api/jobs/job-0", 404)


def test_cancel_frees_the_model_within_a_second_and_the_queue_tells_positions(client):
    long = {"clip": WALK, "keyframes": [0, 40], "length": 3000, "num_inference_steps": 20,
            "include_positions": False, "include_bvh": False}
    short = {"clip": WALK, "keyframes": [0, 20], "include_positions": False}
    a = client.post("/api/jobs", json={"kind": "inbetween", "request": long}).json()
    b = client.post("/api/jobs", json={"kind": "inbetween", "request": short}).json()
    c = client.post("/api/jobs", json={"kind": "inbetween", "request": short}).json()
    assert (a["position"], b["position"], c["position"]) == (0, 1, 2)
    state = wait_status(client, a["id"], ("running",))
    assert state["total"] == 50 * 20 and state["position"] == 0
    assert client.get(f"/api/jobs/{b['id']}").json()["position"] == 1
    assert refused(client, "GET", f"/api/jobs/{a['id']}/result", 409).startswith(f"job {a['id']}: running")
    assert client.delete(f"/api/jobs/{b['id']}").json()["status"] == "cancelled"  # queued: at once
    assert client.get(f"/api/jobs/{c['id']}").json()["position"] == 1
    deadline = time.monotonic() + 60
    while client.get(f"/api/jobs/{a['id']}").json()["done"] < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    t0 = time.monotonic()
    client.delete(f"/api/jobs/{a['id']}")
    state = wait_status(client, a["id"], ("cancelled", "done", "failed"), timeout=5)
    assert state["status"] == "cancelled" and time.monotonic() - t0 < 1.0, state
    assert 2 <= state["done"] < state["total"]
    assert wait_status(client, c["id"], ("done",), timeout=60)["status"] == "done"  # the model went on to c
    assert "cancelled" in refused(client, "GET", f"/api/jobs/{a['id']}/result", 409)
    health = client.get("/api/health").json()
    assert (health["running"], health["queued"]) == (False, 0)


def test_progress_hook_counts_steps_and_cancels(model):
    from kinetween.api import inbetween_clip, stitch
    from kinetween.sampling.inbetween import SampleConfig
    from kinetween.sampling.progress import Cancelled, inbetween_steps

    walk = load_bvh(SHIPPED_CLIPS / f"{WALK}.bvh")
    seen = []
    inbetween_clip(model, walk, [0, 40], length=200, num_samples=2, progress=lambda d, t: seen.append((d, t)))
    total = inbetween_steps(model, 200, 2, SampleConfig())
    assert total == 4 * 5 and seen == [(i, total) for i in range(total + 1)]
    seen.clear()
    stitch(model, [walk.slice(0, 40), walk.slice(40, 80), walk.slice(80, 120)], transition=20,
           progress=lambda d, t: seen.append((d, t)))
    assert seen == [(i, 10) for i in range(11)]

    def stop(done, total):
        if done == 3:
            raise Cancelled("stop")

    with pytest.raises(Cancelled):
        inbetween_clip(model, walk, [0, 40], length=200, progress=stop)


# --- who may ask ---------------------------------------------------------------------------------------------

def test_foreign_host_refused(client):
    up = client.post("/api/clips", json={"name": "mine.bvh", "bvh": (SHIPPED_CLIPS / f"{WALK}.bvh").read_text()})
    clip = up.json()["id"]
    message = refused(client, "GET", f"/api/clips/{clip}/bvh", 403, headers={"Host": "evil.example"})
    assert "evil.example" in message and "--allow-host" in message
    for host in ("localhost:8765", "127.0.0.1:8765", "[::1]:8765", "LOCALHOST"):
        assert client.get(f"/api/clips/{clip}/bvh", headers={"Host": host}).status_code == 200, host


def test_token_needed_when_given(model):
    with TestClient(create_app(model, hosts=("192.168.1.5",), token="s3cret"), base_url="http://192.168.1.5") as c:
        assert "token" in refused(c, "GET", "/api/health", 401)
        assert refused(c, "GET", "/api/health", 401, headers={"X-Kinetween-Token": "wrong"})
        assert c.get("/api/health", headers={"X-Kinetween-Token": "s3cret"}).status_code == 200
        assert c.get("/api/health", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        page = c.get("/?token=s3cret")
        assert page.status_code == 200 and "kinetween_token=s3cret" in page.headers["set-cookie"]
        assert "HttpOnly" in page.headers["set-cookie"] and "SameSite=Strict" in page.headers["set-cookie"]
        assert c.get("/api/health").status_code == 200  # the page's own requests: the cookie
        assert refused(c, "GET", "/api/health", 403, headers={"Host": "localhost.evil.example"})


def test_addon_client_sends_the_token_from_the_address():
    import importlib.util

    from kinetween.server import limits as L

    spec = importlib.util.spec_from_file_location(
        "kt_client", SHIPPED_CLIPS.parent / "blender" / "kinetween_addon" / "client.py")
    client = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(client)
    assert client.split_token("http://10.0.0.2:8765/?token=abc") == ("http://10.0.0.2:8765", "abc")
    assert client.split_token("http://127.0.0.1:8765") == ("http://127.0.0.1:8765", None)
    assert L.host_name("[::1]:80") == "::1" and L.host_name("Example.COM:1") == "example.com"
    assert "my.example" in L.allowed_hosts("127.0.0.1", ["My.Example"])


# --- uploads -------------------------------------------------------------------------------------------------

def huge_translation_bvh(value: str = "1e308") -> str:
    lines = (SHIPPED_CLIPS / f"{WALK}.bvh").read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
    row = lines[first + 3].split()
    row[0] = value
    lines[first + 3] = " ".join(row)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("value", ["1e308", "-3e7"])
def test_upload_refused_like_a_key_pose(client, value):
    text = huge_translation_bvh(value)
    sync = refused(client, "POST", "/api/inbetween", 400, json={"motion": text, "keyframes": [0, 3]})
    up = refused(client, "POST", "/api/clips", 400, json={"name": "motion", "bvh": text})
    assert up == sync and "frame 3" in up and "translation" in up
    assert len(client.get("/api/clips").json()["clips"]) == 3


def test_upload_larger_than_a_response_refused(client, monkeypatch):
    """A clip that GET /api/clips/{id} could not return is refused at upload (the budget made small here)."""
    text = (SHIPPED_CLIPS / f"{WALK}.bvh").read_text()
    monkeypatch.setattr(limits, "MAX_RESPONSE_JOINT_FRAMES", 135 * 22 - 1)
    message = refused(client, "POST", "/api/clips", 413, json={"name": "long.bvh", "bvh": text})
    assert message.startswith("long.bvh: the response would be 135 frames x 22 joints")
    assert len(client.get("/api/clips").json()["clips"]) == 3
