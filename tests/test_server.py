"""``kinetween serve``'s API in-process (FastAPI's TestClient): health, version and the OpenAPI schema, the editor's
static files, the clip store (list, fetch, upload, delete, its limits, malformed uploads with the CLI's message) and
``/api/convert``; every kind of bad input gets a 4xx with the library's one-line message and changes nothing on the
server. In-betweening, constraints, stitching and other rigs are in test_server_inbetween.py,
test_server_constraints.py, test_server_stitch.py and test_server_rig.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402

from conftest import FIXTURES, REAL, run_cli  # noqa: E402
from kinetween.data.bvh import bvh_text, load_bvh, read_bvh_text  # noqa: E402
from kinetween.data.kinematics import global_positions  # noqa: E402
from kinetween.server.app import create_app  # noqa: E402
from kinetween.server.clips import SHIPPED_CLIPS, ClipStore  # noqa: E402
from kinetween.sampling.inbetween import SampleConfig  # noqa: E402
from server_helpers import RUN, WALK, refused, state  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")
MALFORMED = FIXTURES / "malformed"


def test_health_version_and_schema(client, model):
    h = client.get("/api/health").json()
    assert h["status"] == "ok" and h["version"] and h["requests"] == 0 and h["uptime_s"] >= 0
    v = client.get("/api/version").json()
    m = v["model"]
    assert (m["fps"], m["window"], m["checkpoint"], m["trajectory_joint"]) == (15.0, 75, "shipped", "Hips")
    assert m["skeleton"]["names"] == list(model.skeleton.names) and len(m["skeleton"]["parents"]) == 22
    assert m["parameters"] == model.denoiser.num_parameters()
    assert set(v["samplers"]) == {"ddim", "ddpm", "paper", "dpmsolver"}
    assert v["defaults"]["sampler"] == "ddim" and v["defaults"]["num_inference_steps"] == 5
    assert v["defaults"]["noise_scale"] == SampleConfig().noise_scale
    assert v["limits"]["upload_bytes"] == 16 << 20
    paths = client.get("/openapi.json").json()["paths"]
    assert {"/api/health", "/api/version", "/api/clips", "/api/clips/{clip_id}", "/api/clips/{clip_id}/bvh",
            "/api/inbetween", "/api/stitch", "/api/convert"} <= set(paths)
    schema = client.get("/openapi.json").json()["components"]["schemas"]["InbetweenRequest"]["properties"]
    assert {"clip", "motion", "keyframes", "at", "pose_frames", "num_samples", "seed", "sampler",
            "num_inference_steps", "length"} <= set(schema)
    assert client.get("/docs").status_code == 200


def test_editor_and_vendored_three_are_served(client):
    page = client.get("/")
    assert page.status_code == 200 and "importmap" in page.text and "/static/js/ui.js" in page.text
    for path in ("js/ui.js", "js/main.js", "js/clips.js", "js/groups.js", "js/snapshot.js", "js/generate.js",
                 "js/viewer.js", "js/figure.js", "js/posing.js", "js/bvh.js", "js/rig.js", "js/timeline.js",
                 "js/result.js", "js/work.js", "js/api.js",
                 "vendor/three/three.module.js", "vendor/three/three.core.js", "vendor/three/OrbitControls.js",
                 "vendor/three/TransformControls.js"):
        r = client.get(f"/static/{path}")
        assert r.status_code == 200 and "javascript" in r.headers["content-type"], path
    help_page = client.get("/static/help.html")  # the page's API help: works offline, unlike /docs
    assert help_page.status_code == 200 and "/openapi.json" in help_page.text
    licence = client.get("/static/vendor/three/LICENSE")
    assert licence.status_code == 200 and "MIT License" in licence.text
    assert refused(client, "GET", "/static/../app.py", 404)
    assert refused(client, "GET", "/api/nothing", 404) == "GET /api/nothing: not found"


def test_clips_list_fetch_upload_delete(client):
    clips = {c["id"]: c for c in state(client)}
    assert {p.stem for p in SHIPPED_CLIPS.glob("*.bvh")} == set(clips)
    walk = clips[WALK]
    assert (walk["source"], walk["frames"], walk["fps"], walk["joints"], walk["matches_model"]) == \
        ("shipped", 135, 30.0, 22, True)

    data = client.get(f"/api/clips/{WALK}").json()
    motion = load_bvh(SHIPPED_CLIPS / f"{WALK}.bvh")
    assert data["motion"]["bvh"] == bvh_text(motion)
    assert np.allclose(data["motion"]["positions"], global_positions(motion), atol=1e-3)
    at15 = client.get(f"/api/clips/{WALK}?fps=15&include_bvh=false").json()["motion"]
    assert (at15["frames"], at15["fps"], at15["bvh"]) == (68, 15.0, None)
    download = client.get(f"/api/clips/{WALK}/bvh")
    assert download.text == bvh_text(motion) and f'filename="{WALK}.bvh"' in download.headers["content-disposition"]

    text = (REAL / "dataset-1_bow_sad_001.bvh").read_text()
    up = client.post("/api/clips", json={"name": "../../etc/bow.bvh", "bvh": text})
    assert up.status_code == 201
    info = up.json()
    assert info["source"] == "upload" and info["name"] == ".._.._etc_bow.bvh" and info["matches_model"]
    assert info["frames"] == load_bvh(REAL / "dataset-1_bow_sad_001.bvh").num_frames
    assert info["id"] in {c["id"] for c in state(client)}
    assert client.get(f"/api/clips/{info['id']}").json()["motion"]["bvh"] == bvh_text(read_bvh_text(text))
    assert client.delete(f"/api/clips/{info['id']}").status_code == 204
    assert info["id"] not in {c["id"] for c in state(client)}
    assert "no clip with id" in refused(client, "GET", f"/api/clips/{info['id']}", 404)


@pytest.mark.parametrize("name", sorted(p.name for p in MALFORMED.glob("*.bvh")))
def test_malformed_upload_gets_the_cli_message(client, capsys, monkeypatch, name):
    """The message for a malformed BVH is the one `kinetween info` prints for the same file."""
    monkeypatch.chdir(MALFORMED)
    rc, _, err = run_cli(capsys, "info", name)
    assert rc == 1
    message = refused(client, "POST", "/api/clips", 400, json={"name": name, "bvh": (MALFORMED / name).read_text()})
    assert err.strip() == f"kinetween: error: {message}"


def test_clip_requests_refused(client, model):
    assert "cannot be deleted" in refused(client, "DELETE", f"/api/clips/{WALK}", 400)
    assert "no clip with id 'x'" in refused(client, "DELETE", "/api/clips/x", 404)
    assert refused(client, "POST", "/api/clips", 422, json={"name": "a.bvh"}) == "bvh: Field required"
    assert refused(client, "POST", "/api/clips", 422, json={"bvh": 5}) == "bvh: Input should be a valid string"
    assert refused(client, "POST", "/api/clips", 422, json={"bvh": "x", "path": "/etc/passwd"}).startswith("path:")
    assert refused(client, "POST", "/api/clips", 422, content=b"{not json",
                   headers={"Content-Type": "application/json"}).startswith("1: JSON decode error")
    assert refused(client, "GET", f"/api/clips/{WALK}?fps=0", 400).startswith("fps: must be a frame rate")


def test_upload_limit_and_clip_limit(model):
    text = (REAL / "dataset-1_bow_sad_001.bvh").read_text()
    with TestClient(create_app(model, upload_bytes=len(text) // 2, clips=ClipStore(max_clips=1))) as c:
        message = refused(c, "POST", "/api/clips", 413, json={"bvh": text})
        assert message.startswith("request body: more than the") and "--max-upload-mb" in message

        def chunks():  # no Content-Length: refused once the bytes received pass the limit
            yield b'{"bvh": "'
            for i in range(0, len(text), 4096):
                yield json.dumps(text[i:i + 4096])[1:-1].encode()
            yield b'"}'

        assert refused(c, "POST", "/api/clips", 413, content=chunks(),
                       headers={"Content-Type": "application/json"}) == message
        small = (REAL / "dataset-2_run_active_001.bvh").read_text()
        small = small[:small.index("MOTION")] + "MOTION\nFrames: 1\nFrame Time: 0.033333\n" + \
            small.split("Frame Time:")[1].splitlines()[1] + "\n"
        assert c.post("/api/clips", json={"bvh": small}).status_code == 201
        assert "holds 1 uploaded clips already" in refused(c, "POST", "/api/clips", 507, json={"bvh": small})


def test_convert(client, tmp_path):
    glb = client.post("/api/convert", json={"clip": RUN, "format": "glb", "name": "run/../x"})
    assert glb.status_code == 200 and glb.content[:4] == b"glTF"
    assert glb.headers["content-type"] == "model/gltf-binary" and 'filename="run_.._x.glb"' in \
        glb.headers["content-disposition"]
    from kinetween.gltf import gltf_bytes

    assert glb.content == gltf_bytes(load_bvh(SHIPPED_CLIPS / f"{RUN}.bvh"), name="run_.._x")
    text = (SHIPPED_CLIPS / f"{RUN}.bvh").read_text()
    gltf = client.post("/api/convert", json={"motion": text, "format": "gltf"})
    assert gltf.json()["asset"]["version"] == "2.0"
    bvh = client.post("/api/convert", json={"motion": text, "format": "bvh"})
    assert bvh.text == bvh_text(read_bvh_text(text))
    assert refused(client, "POST", "/api/convert", 422, json={"clip": RUN, "format": "fbx"}).startswith("format:")
    assert refused(client, "POST", "/api/convert", 400, json={"format": "glb"}).startswith("motion: give exactly one")
