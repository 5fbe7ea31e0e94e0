"""``kinetween serve``'s API in-process (FastAPI's TestClient): every endpoint, every kind of bad input (a 4xx with the
library's one-line message, and nothing changed on the server), and agreement with the library and the CLI."""

from __future__ import annotations

import json
import warnings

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

pytestmark = pytest.mark.usefixtures("one_thread")
WALK, RUN = "dataset-1_walk_happy_002", "dataset-2_run_active_001"
MALFORMED = FIXTURES / "malformed"


def state(client) -> list:
    """Everything a request could change: the clips the server holds."""
    return client.get("/api/clips").json()["clips"]


def refused(client, method, path, status, **kw) -> str:
    """The one-line message of a refused request, after checking its status and that nothing changed."""
    before = state(client)
    r = client.request(method, path, **kw)
    assert r.status_code == status, r.text
    message = r.json()["error"]
    assert isinstance(message, str) and message and "\n" not in message
    assert state(client) == before
    return message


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


def _keyed_positions(clip: str, fps: float = 15.0):
    return global_positions(load_bvh(SHIPPED_CLIPS / f"{clip}.bvh").resample(fps))


def test_inbetween_forms_keep_key_poses(client, model):
    keys = [0, 1, 2, 40, 60]
    r = client.post("/api/inbetween", json={"clip": WALK, "keyframes": "0-2,40,60", "length": 70, "seed": 1})
    assert r.status_code == 200, r.text
    out = r.json()
    assert (out["frames"], out["fps"], out["keyframes"], out["seed"], out["sampler"], out["num_inference_steps"]) == \
        (70, 15.0, keys, 1, "ddim", 5)
    [m] = out["motions"]
    pos = np.array(m["positions"])
    assert pos.shape == (70, 22, 3)
    assert np.allclose(pos[keys], _keyed_positions(WALK)[keys], atol=2e-3)
    assert np.allclose(global_positions(read_bvh_text(m["bvh"])), pos, atol=2e-3)
    assert out["seconds"] > 0 and client.get("/api/health").json()["requests"] == 1

    # Retimed: the poses of frames 0-2 and 40 at output frames 0-2 and 50.
    r = client.post("/api/inbetween", json={"clip": WALK, "pose_frames": [0, 1, 2, 40], "at": [0, 1, 2, 50]}).json()
    pos = np.array(r["motions"][0]["positions"])
    assert r["frames"] == 51 and r["keyframes"] == [0, 1, 2, 50]
    assert np.allclose(pos[[0, 1, 2, 50]], _keyed_positions(WALK)[[0, 1, 2, 40]], atol=2e-3)

    # Poses form with BVH text: every frame of the motion is a key pose.
    poses = load_bvh(SHIPPED_CLIPS / f"{RUN}.bvh").resample(15.0)
    poses = poses.with_frames(poses.local_rotations[[0, 20]], poses.local_positions[[0, 20]])
    r = client.post("/api/inbetween", json={"motion": bvh_text(poses), "at": [0, 30], "num_samples": 3,
                                            "include_bvh": False}).json()
    assert r["frames"] == 31 and len(r["motions"]) == 3 and r["motions"][0]["bvh"] is None
    variants = [np.array(m["positions"]) for m in r["motions"]]
    assert not np.allclose(variants[0], variants[1])
    for v in variants:
        assert np.allclose(v[[0, 30]], global_positions(poses), atol=2e-3)


def test_inbetween_is_the_cli_output(client, capsys, tmp_path):
    """The same request as `kinetween inbetween` gives the same BVH text, to the byte."""
    clip = SHIPPED_CLIPS / f"{WALK}.bvh"
    rc, _, err = run_cli(capsys, "inbetween", "--clip", clip, "--keyframes", "0-9,40", "--seed", 7, "--samples", 2,
                         "--sampler", "ddpm", "--num-inference-steps", 4, "--noise-scale", 0.3, "--out", tmp_path / "o.bvh")
    assert rc == 0, err
    r = client.post("/api/inbetween", json={"clip": WALK, "keyframes": "0-9,40", "seed": 7, "num_samples": 2,
                                            "sampler": "ddpm", "num_inference_steps": 4, "noise_scale": 0.3}).json()
    assert [m["bvh"] for m in r["motions"]] == [(tmp_path / f"o_{i}.bvh").read_text() for i in range(2)]
    same = client.post("/api/inbetween", json={"clip": WALK, "keyframes": "0-9,40", "seed": 7, "num_samples": 2,
                                               "sampler": "ddpm", "num_inference_steps": 4, "noise_scale": 0.3}).json()
    assert same["motions"] == r["motions"] and r["noise_scale"] == 0.3
    hotter = client.post("/api/inbetween", json={"clip": WALK, "keyframes": "0-9,40", "seed": 7, "num_samples": 2,
                                                 "sampler": "ddpm", "num_inference_steps": 4}).json()
    assert hotter["motions"][0]["bvh"] != r["motions"][0]["bvh"]  # the scale reached the sampler
    interp = client.post("/api/inbetween", json={"clip": WALK, "keyframes": [0, 40], "method": "interpolation"})
    assert interp.status_code == 200 and interp.json()["method"] == "interpolation"


def test_inbetween_fps_is_the_cli_fps(client, capsys, tmp_path):
    """``fps`` returns the motions resampled as ``--fps`` writes them (the Blender add-on asks for the scene's rate);
    key frames still count at the model's fps, and a bad rate is the CLI's message."""
    clip = SHIPPED_CLIPS / f"{WALK}.bvh"
    rc, _, err = run_cli(capsys, "inbetween", "--clip", clip, "--keyframes", "0-9,40", "--seed", 3, "--fps", 30,
                         "--out", tmp_path / "o.bvh")
    assert rc == 0, err
    r = client.post("/api/inbetween", json={"clip": WALK, "keyframes": "0-9,40", "seed": 3, "fps": 30}).json()
    assert (r["fps"], r["frames"], r["keyframes"]) == (30.0, 81, list(range(10)) + [40])
    assert r["motions"][0]["bvh"] == (tmp_path / "o.bvh").read_text()
    assert np.array(r["motions"][0]["positions"]).shape == (81, 22, 3)
    message = refused(client, "POST", "/api/inbetween", 400, json={"clip": WALK, "keyframes": [0, 40], "fps": 0})
    assert message.startswith("fps: must be a frame rate from")


def test_inbetween_errors_are_the_cli_messages(client, capsys, tmp_path):
    clip = SHIPPED_CLIPS / f"{RUN}.bvh"
    rc, _, err = run_cli(capsys, "inbetween", "--clip", clip, "--keyframes", "0-9,40", "--out", tmp_path / "o.bvh")
    assert rc == 1
    message = refused(client, "POST", "/api/inbetween", 400, json={"clip": RUN, "keyframes": "0-9,40"})
    assert message == "keyframes: frame 40 is past the end of the clip (34 frames at 15 fps from source frame 0)"
    assert err.strip() == f"kinetween: error: --{message}"  # the parameter named as the flag
    rc, _, err = run_cli(capsys, "inbetween", "--clip", clip, "--keyframes", "0,5", "--samples", 3, "--sampler",
                         "ddpm", "--eta", 0.5, "--out", tmp_path / "o.bvh")
    message = refused(client, "POST", "/api/inbetween", 400, json={"clip": RUN, "keyframes": "0,5", "num_samples": 3,
                                                                   "sampler": "ddpm", "eta": 0.5})
    assert message.startswith("eta: ") and rc == 1 and err.strip() == f"kinetween: error: --{message}"


OTHER_SKELETON = (FIXTURES / "synthetic_root_positions.bvh").read_text()
BAD_INBETWEEN = [
    ({"clip": WALK}, 400, "keyframes: give exactly one of keyframes"),
    ({"clip": WALK, "keyframes": [0], "at": [0]}, 400, "keyframes: give exactly one of keyframes"),
    ({"keyframes": [0, 9]}, 400, "motion: give exactly one of a clip id"),
    ({"clip": WALK, "motion": OTHER_SKELETON, "keyframes": [0]}, 400, "motion: give exactly one of a clip id"),
    ({"clip": "walk", "keyframes": [0]}, 404, "clip: no clip with id 'walk'"),
    ({"motion": "HIERARCHY\n", "keyframes": [0]}, 400, "motion:1: unexpected end of file inside HIERARCHY"),
    ({"motion": OTHER_SKELETON, "keyframes": [0, 5]}, 400, "not the model's skeleton, and it does not map onto the "
     "model's body: left arm: no forearm/elbow joint"),
    ({"clip": WALK, "keyframes": "0-x"}, 400, "keyframes: cannot read '0-x' in the frame list"),
    ({"clip": WALK, "keyframes": [0, 99999]}, 400, "keyframes: frame 99999 is outside 0..9999"),
    ({"clip": WALK, "keyframes": []}, 400, "keyframes: no key frame given"),
    ({"clip": WALK, "keyframes": [0, 5, 5]}, 400, "key frames"),
    ({"clip": WALK, "keyframes": [0, 5], "length": 0}, 400, "length: must be an integer from 1 to 10000"),
    ({"clip": WALK, "keyframes": [0, 5], "length": 3}, 400, "key frames: frame 5 is outside the output's 0..2"),
    ({"clip": WALK, "keyframes": [0, 5], "num_samples": 0}, 400, "num_samples: must be an integer from 1 to 100"),
    ({"clip": WALK, "keyframes": [0, 5], "num_samples": 101}, 400, "num_samples: must be an integer from 1 to 100"),
    ({"clip": WALK, "keyframes": [0, 5], "num_samples": "2"}, 422, "num_samples: Input should be a valid integer"),
    ({"clip": WALK, "keyframes": [0, 5], "num_samples": True}, 422, "num_samples: Input should be a valid integer"),
    ({"clip": WALK, "keyframes": [0, 5], "seed": -1}, 400, "seed: must be an integer from 0 to"),
    ({"clip": WALK, "keyframes": [0, 5], "sampler": "euler"}, 400, "sampler: unknown sampler 'euler'"),
    ({"clip": WALK, "keyframes": [0, 5], "num_inference_steps": -1}, 400, "num_inference_steps: must be from 0"),
    ({"clip": WALK, "keyframes": [0, 5], "eta": 2}, 400, "eta: must be in [0, 1]"),
    ({"clip": WALK, "keyframes": [0, 5], "noise_scale": 3}, 400, "noise_scale: must be in [0, 2]"),
    ({"clip": WALK, "keyframes": [0, 5], "blend_frames": -1}, 400, "blend_frames: must be from 0"),
    ({"clip": WALK, "keyframes": [0, 5], "method": "magic"}, 422, "method: Input should be"),
    ({"clip": WALK, "keyframes": [0, 5], "start_frame": 500}, 400, "start_frame: 500 is outside the clip's 0..134"),
    ({"clip": WALK, "at": [0, 5], "start_frame": 3}, 400, "start_frame: does not go with at alone"),
    ({"clip": WALK, "at": [0, 5]}, 400, "at: 2 frames given for the 135 poses"),
    ({"clip": WALK, "keyframes": [0, 5], "pose_frames": [0, 5]}, 400, "pose_frames: needs at"),
    ({"clip": WALK, "pose_frames": [0, 5, 6], "at": [0, 5]}, 400, "pose_frames: 3 frames given for the 2 in at"),
    ({"clip": WALK, "pose_frames": [0, 90], "at": [0, 5]}, 400, "pose_frames: frame 90 is past the end of the clip"),
    ({"clip": WALK, "pose_frames": [0, 5], "at": [0, 5], "start_frame": -1}, 400, "start_frame: -1 is outside"),
    ({"clip": WALK, "keyframes": [0, 5], "out": "/tmp/x.bvh"}, 422, "out: Extra inputs are not permitted"),
]


@pytest.mark.parametrize("body,status,start", BAD_INBETWEEN, ids=[str(i) for i in range(len(BAD_INBETWEEN))])
def test_bad_inbetween_requests(client, body, status, start):
    message = refused(client, "POST", "/api/inbetween", status, json=body)
    assert message.startswith(start) or start in message, message
    assert client.get("/api/health").json()["requests"] == 0


# --- constraints (issue 16): partial-body keys, a root path, planted feet --------------------------------------

TOL_CM = 1e-4
KEYS = list(range(10)) + [40]


def test_joint_groups_listing(client, model):
    from kinetween.api import joint_groups

    groups = client.get("/api/joint-groups").json()["groups"]
    assert {g["name"]: g["joints"] for g in groups} == joint_groups(model)
    assert groups[0]["name"] == "all" and len(groups[0]["joints"]) == 21  # every moving joint: not joint_Root
    assert {g["name"]: g["joints"] for g in groups}["left-leg"] == ["UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L"]
    assert "/api/joint-groups" in client.get("/openapi.json").json()["paths"]
    schema = client.get("/openapi.json").json()["components"]["schemas"]["InbetweenRequest"]["properties"]
    assert {"joints", "path", "path_clip", "path_facing", "fix_feet"} <= set(schema)


def _path_rows(model, yaw: bool) -> list[list]:
    """A curved ground path from the last key pose before it (output frame 9) over output frames 10-39 (with a
    turning facing, in degrees)."""
    start = _keyed_positions(WALK)[9, model.layout.trajectory_joint]
    return [[f, float(start[0] + 3 * (f - 10)), float(start[2] + 0.05 * (f - 10) ** 2)] + ([2.0 * f] if yaw else [])
            for f in range(10, 40)]


def _in_frame_of(motion, frame: int, joints: list[int], anchor: int) -> np.ndarray:
    """World positions of ``joints`` at ``frame`` in the frame of joint ``anchor`` (what keying them fixes when
    the chain above them is free)."""
    from kinetween.data.kinematics import forward_kinematics

    rot, pos = forward_kinematics(motion.local_rotations, motion.local_positions, motion.skeleton.parents)
    return (pos[frame, joints] - pos[frame, anchor]) @ rot[frame, anchor]


def _yaw(motion, layout) -> np.ndarray:
    from kinetween.data.features import facing_yaw
    from kinetween.data.kinematics import forward_kinematics

    rot, pos = forward_kinematics(motion.local_rotations, motion.local_positions, motion.skeleton.parents)
    return facing_yaw(pos, rot[:, layout.trajectory_joint], layout)


CONSTRAINTS = ["joints-object", "joints-string", "path", "path-yaw", "path-clip", "path-clip-no-facing", "fix-feet"]


@pytest.mark.parametrize("kind", CONSTRAINTS)
def test_constraint_is_the_library_output_and_is_met(client, model, tmp_path, kind):
    """Each constraint through the API gives the BVH text `api.inbetween_clip` writes for the same arguments, and
    the output meets it to 1e-4 cm (read back from that BVH text)."""
    from kinetween.api import inbetween_clip

    walk, traj = SHIPPED_CLIPS / f"{WALK}.bvh", model.layout.trajectory_joint
    walk15 = load_bvh(walk).resample(15.0)
    body, kw = {}, {}
    if kind == "joints-object":
        body, kw = {"joints": {"40": ["legs", "root"]}}, {"joints": {40: "legs,root"}}
    elif kind == "joints-string":
        body, kw = {"joints": "40:legs,root;5:arms"}, {"joints": {40: "legs,root", 5: "arms"}}
    elif kind in ("path", "path-yaw"):
        rows = _path_rows(model, kind == "path-yaw")
        (tmp_path / "p.csv").write_text("\n".join(",".join(repr(v) for v in r) for r in rows) + "\n")
        body, kw = {"path": rows}, {"path": tmp_path / "p.csv"}  # the CLI's --path file with the same rows
    elif kind == "path-clip":
        body, kw = {"path_clip": WALK, "length": 60}, {"path_from": walk, "length": 60}
    elif kind == "path-clip-no-facing":
        body, kw = {"path_clip": RUN, "path_facing": False}, {"path_from": SHIPPED_CLIPS / f"{RUN}.bvh",
                                                              "path_facing": False}
    elif kind == "fix-feet":
        body, kw = {"fix_feet": True}, {"fix_feet": True}
    r = client.post("/api/inbetween", json={"clip": WALK, "keyframes": "0-9,40", "seed": 2, "num_samples": 2, **body})
    assert r.status_code == 200, r.text
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        library = inbetween_clip(model, walk, KEYS, seed=2, num_samples=2, **kw)
    assert [m["bvh"] for m in r.json()["motions"]] == [bvh_text(m) for m in library]
    # The CLI's warnings come back with the answer: none here (a borrowed path is anchored at the key pose it takes
    # over from, not 8.8 m away where the run was; the path rows start at the key pose)
    assert r.json()["warnings"] == list(dict.fromkeys(str(w.message) for w in caught)) == []
    out = read_bvh_text(r.json()["motions"][0]["bvh"])
    names = list(model.skeleton.names)
    g, key = global_positions(out), global_positions(walk15)
    whole = [f for f in KEYS if f not in kw.get("joints", {})]
    assert np.abs(g[whole] - key[whole]).max() < TOL_CM  # whole key poses kept
    if kind.startswith("joints"):
        legs = [names.index(n) for n in ("Hips", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "UpperLeg_R",
                                         "LowerLeg_R", "Foot_R", "Toes_R")]
        assert np.abs(g[40, legs] - key[40, legs]).max() < TOL_CM  # legs and root keyed: their world positions
        assert np.abs(g[40] - key[40]).max() > 1  # the rest of the body generated
        if kind == "joints-string":  # the arms keyed, the chest not: the arms' pose in the chest's frame
            arms = [j for j, n in enumerate(names) if any(p in n for p in ("Shoulder", "Arm", "Hand"))]
            chest = names.index("Chest")
            assert np.abs(_in_frame_of(out, 5, arms, chest) - _in_frame_of(walk15, 5, arms, chest)).max() < TOL_CM
    elif kind.startswith("path"):
        if kind in ("path", "path-yaw"):
            rows = np.array(body["path"])
            frames, xz = rows[:, 0].astype(int), rows[:, 1:3]
            yaw = np.deg2rad(rows[:, 3]) if rows.shape[1] == 4 else None
        else:
            source = load_bvh(SHIPPED_CLIPS / f"{body['path_clip']}.bvh").resample(15.0)
            frames = np.array([f for f in range(min(out.num_frames, source.num_frames)) if f not in KEYS])
            track = global_positions(source)[:, traj][:, [0, 2]]  # anchored at key 9, the key it takes over from
            xz = track[frames] - track[9] + g[9, traj, [0, 2]]
            yaw = _yaw(source, model.layout)[frames] if body.get("path_facing", True) else None
        assert np.abs(g[frames][:, traj, [0, 2]] - xz).max() < TOL_CM
        if yaw is not None:
            turn = (_yaw(out, model.layout)[frames] - yaw + np.pi) % (2 * np.pi) - np.pi
            assert np.abs(turn).max() < 1e-5
    else:
        free = client.post("/api/inbetween", json={"clip": WALK, "keyframes": "0-9,40", "seed": 2}).json()
        assert free["motions"][0]["bvh"] != r.json()["motions"][0]["bvh"]  # the feet were moved


def test_constraints_together_in_the_retimed_form(client, model):
    """Legs keyed on a retimed key, the walk's root path and fixed feet, as the editor sends them: the same as
    `api.inbetween_poses` with those arguments."""
    from kinetween.api import inbetween_poses

    walk15 = load_bvh(SHIPPED_CLIPS / f"{WALK}.bvh").resample(15.0)
    src, at = list(range(10)) + [40], list(range(10)) + [50]
    body = {"clip": WALK, "pose_frames": src, "at": at, "length": 60, "joints": {"50": ["legs"]},
            "path_clip": WALK, "fix_feet": True, "seed": 4}
    r = client.post("/api/inbetween", json=body)
    assert r.status_code == 200, r.text
    poses = walk15.with_frames(walk15.local_rotations[src], walk15.local_positions[src])
    [expected] = inbetween_poses(model, poses, at, length=60, joints={50: "legs"}, path_from=walk15, fix_feet=True,
                                 seed=4)
    assert r.json()["motions"][0]["bvh"] == bvh_text(expected)
    out = read_bvh_text(r.json()["motions"][0]["bvh"])
    names = list(model.skeleton.names)
    legs = [names.index(n) for n in ("UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "UpperLeg_R", "LowerLeg_R",
                                     "Foot_R", "Toes_R")]
    hips = names.index("Hips")
    assert np.abs(_in_frame_of(out, 50, legs, hips) - _in_frame_of(walk15, 40, legs, hips)).max() < TOL_CM


BAD_CONSTRAINTS = [
    ({"joints": {"40": ["lgs"]}}, 400, "joints: frame 40: unknown joint group 'lgs'; groups: all, root,"),
    ({"joints": "40:legs,nose"}, 400, "joints: frame 40: unknown joint group 'nose'"),
    ({"joints": {"41": "legs"}}, 400, "joints: frame 41 is not a key frame (key frames: 0,1,2,3,4,5,6,7,8,9,40)"),
    ({"joints": "40legs"}, 400, "joints: cannot read '40legs'; expected FRAMES:GROUPS, e.g. 40:legs,root"),
    ({"joints": "40:legs;40:arms"}, 400, "joints: frame 40 is given twice"),
    ({"joints": {"x": "legs"}}, 400, "joints: 'x' is not a frame number"),
    ({"joints": {"40": 5}}, 400, "joints: frame 40: expected group names, got '5'"),
    ({"joints": {"40": []}}, 400, "joints: frame 40: expected group names"),
    ({"joints": {}}, 400, "joints: expected \"FRAME:GROUPS;...\" or an object"),
    ({"joints": [40]}, 400, "joints: expected \"FRAME:GROUPS;...\" or an object"),
    ({"keyframes": [0, 40], "joints": "0:legs;40:arms"}, 400, "joints: at least one key frame must be a whole pose"),
    ({"path": [[10, 1]]}, 400, "path: row 1: expected 3 or 4 values (frame, x, z[, yaw]), got 2"),
    ({"path": [[10, 1, 2], [11, 1, 2, 3]]}, 400, "path: row 2: expected 3 values like the rows before, got 4"),
    ({"path": [[-1, 0, 0]]}, 400, "path: row 1: frame must be a non-negative integer, got '-1'"),
    ({"path": [[1.5, 0, 0]]}, 400, "path: row 1: frame must be a non-negative integer, got '1.5'"),
    ({"path": [[10, "a", 0]]}, 400, "path: row 1: not a number: 'a'"),
    ({"path": [[10, 0, True]]}, 400, "path: row 1: not a number: 'true'"),
    ({"path": [[10, 1e8, 0]]}, 400, "path: row 1: values must be finite and within 1e7"),
    ({"path": [[10, 0, 0], [10, 1, 1]]}, 400, "path: row 2: frame 10 is given twice"),
    ({"path": [5]}, 400, "path: row 1: expected 3 or 4 values (frame, x, z[, yaw]), got '5'"),
    ({"path": []}, 400, "path: no path rows"),
    ({"path": "/etc/passwd"}, 400, "path: expected a list of [frame, x, z] or [frame, x, z, yaw] rows, got '/etc/pa"),
    ({"path": [[100, 0, 0]]}, 400, "path: frame 100 is past the output's last frame 40"),
    ({"path": [[10, 0, 0]], "path_clip": RUN}, 400, "path: give path (rows of frame, x, z[, yaw]) or path_clip"),
    ({"path_clip": "nope"}, 404, "path_clip: no clip with id 'nope'"),
    ({"path_facing": False}, 400, "path_facing: goes with path_clip"),
    ({"path_clip": RUN, "path_facing": "no"}, 422, "path_facing: Input should be a valid boolean"),
    ({"fix_feet": 1}, 422, "fix_feet: Input should be a valid boolean"),
    ({"path_clip": 5}, 422, "path_clip: Input should be a valid string"),
]


@pytest.mark.parametrize("body,status,start", BAD_CONSTRAINTS, ids=[str(i) for i in range(len(BAD_CONSTRAINTS))])
def test_bad_constraints_are_refused(client, body, status, start):
    message = refused(client, "POST", "/api/inbetween", status, json={"clip": WALK, "keyframes": "0-9,40", **body})
    assert message.startswith(start), message
    assert client.get("/api/health").json()["requests"] == 0


def test_constraint_refusals_that_json_cannot_say_directly(client, model):
    """A NaN in a path row (Python's JSON reader accepts it) and a path clip on another skeleton."""
    body = '{"clip": "%s", "keyframes": "0-9,40", "path": [[10, NaN, 0]]}' % WALK
    message = refused(client, "POST", "/api/inbetween", 400, content=body, headers={"Content-Type": "application/json"})
    assert message.startswith("path: row 1: values must be finite and within 1e7")
    other = client.post("/api/clips", json={"name": "other.bvh", "bvh": OTHER_SKELETON}).json()["id"]
    message = refused(client, "POST", "/api/inbetween", 400, json={"clip": WALK, "keyframes": "0-9,40",
                                                                   "path_clip": other})
    assert message.startswith("path_clip: other.bvh is not on the model's skeleton and does not map onto its body "
                              "(left arm: no forearm/elbow joint")
    assert client.get("/api/health").json()["requests"] == 0


def test_stitch(client):
    r = client.post("/api/stitch", json={"clips": [{"clip": RUN}, {"clip": WALK}], "transition": 20, "seed": 3})
    assert r.status_code == 200, r.text
    out = r.json()
    assert (out["frames"], out["fps"], out["transitions"]) == (68 + 20 + 135, 30.0, [[68, 87]])
    run = load_bvh(SHIPPED_CLIPS / f"{RUN}.bvh")
    pos = np.array(out["motion"]["positions"])
    assert np.allclose(pos[:68], global_positions(run), atol=2e-3)  # A unchanged
    assert read_bvh_text(out["motion"]["bvh"]).num_frames == out["frames"]
    text = (SHIPPED_CLIPS / f"{RUN}.bvh").read_text()
    three = client.post("/api/stitch", json={"clips": [{"clip": RUN}, {"motion": text}, {"clip": RUN}],
                                             "transition": 10, "method": "interpolation"}).json()
    assert three["frames"] == 3 * 68 + 20 and three["transitions"] == [[68, 77], [146, 155]]


@pytest.mark.parametrize("body,status,start", [
    ({"clips": [{"clip": RUN}], "transition": 20}, 400, "clips: stitching needs two or more clips, got 1"),
    ({"clips": [{"clip": RUN}, {"clip": WALK}], "transition": 0}, 400, "transition: must be an integer from 1"),
    ({"clips": [{"clip": RUN}, {"clip": WALK}]}, 422, "transition: Field required"),
    ({"clips": [{"clip": RUN}, {}], "transition": 5}, 400, "clip 2: give exactly one of a clip id"),
    ({"clips": [{"clip": RUN}, {"motion": "HIERARCHY"}], "transition": 5}, 400, "clip 2:1: "),
    ({"clips": [{"clip": RUN}, {"clip": "nope"}], "transition": 5}, 404, "clip: no clip with id 'nope'"),
    ({"clips": [{"clip": RUN}, {"clip": WALK}], "transition": 5, "method": "x"}, 422, "method: Input should be"),
])
def test_bad_stitch_requests(client, body, status, start):
    assert refused(client, "POST", "/api/stitch", status, json=body).startswith(start)


def test_stitch_clips_at_different_rates_is_the_library_message(client):
    half = bvh_text(load_bvh(SHIPPED_CLIPS / f"{WALK}.bvh").resample(15.0))
    message = refused(client, "POST", "/api/stitch", 400,
                      json={"clips": [{"clip": RUN}, {"motion": half}], "transition": 5})
    assert message == "clip 2 is at 15 fps, clip 1 at 30: resample them to one rate"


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



# --------------------------------------------------------------------------------------- another rig

def test_a_clip_of_another_rig_in_betweens_and_stitches_on_its_own_skeleton(client):
    """An upload on a Mixamo-named, Z-up, metre rig with a split spine, a twist bone, fingers and an A-pose rest
    (tests/test_retarget.py): listed as mapping onto the model, returned with its own skeleton, and every key pose
    of the downloaded BVH exact on every joint (fingers included); a map object and a reference frame go through;
    a map that names no joint of the rig is one line naming it."""
    from kinetween.data.retarget import standing_height
    from kinetween.data.rig_mapping import detect_mapping, mapping_to_json
    from test_retarget import everything

    rig = read_bvh_text(bvh_text(everything(load_bvh(SHIPPED_CLIPS / f"{WALK}.bvh"))), "rig")  # BVH joint order
    info = client.post("/api/clips", json={"name": "mixamo.bvh", "bvh": bvh_text(rig)}).json()
    assert (info["matches_model"], info["maps_onto_model"], info["rig_error"]) == (False, True, None)
    data = client.get(f"/api/clips/{info['id']}", params={"fps": 30}).json()
    assert data["skeleton"]["names"] == list(rig.skeleton.names)
    assert data["skeleton"]["names"][data["skeleton"]["trajectory_joint"]] == "mixamorig:Hips"
    assert np.asarray(data["motion"]["positions"]).shape[1] == rig.skeleton.num_joints
    # its mapping, as `kinetween map` finds it (the editor draws sides and finds limbs from it)
    assert data["rig"] == {k: v for k, v in mapping_to_json(detect_mapping(rig.skeleton)).items()
                           if k in ("body", "unmapped", "notes")}
    assert data["rig"]["body"]["Hand_L"] == ["mixamorig:LeftHand"] and "L_Index1" in data["rig"]["unmapped"]
    keys = list(range(10)) + [30]
    height = standing_height(rig.skeleton)
    for extra in ({}, {"map": mapping_to_json(detect_mapping(rig.skeleton)), "reference_frame": 0}):
        r = client.post("/api/inbetween", json={"clip": info["id"], "keyframes": "0-9,30", "seed": 1,
                                                "num_inference_steps": 2, **extra})
        assert r.status_code == 200, r.text
        out = r.json()
        assert out["skeleton"]["names"] == list(rig.skeleton.names)
        assert out["skeleton"]["names"][out["skeleton"]["trajectory_joint"]] == "mixamorig:Hips"
        got = read_bvh_text(out["motions"][0]["bvh"], "out")
        assert got.skeleton.names == rig.skeleton.names and got.num_frames == 31
        err = np.abs(global_positions(got)[keys] - global_positions(rig.resample(got.fps))[keys]).max()
        assert err / height <= 1e-4
        assert np.abs(np.asarray(out["motions"][0]["positions"]) - global_positions(got)).max() < 2e-3
    bad = mapping_to_json(detect_mapping(rig.skeleton))
    bad["body"]["Head"] = ["nope"]
    message = refused(client, "POST", "/api/inbetween", 400, json={"clip": info["id"], "keyframes": "0-9,30",
                                                                   "method": "interpolation", "map": bad})
    assert "nope" in message and "\n" not in message
    message = refused(client, "POST", "/api/inbetween", 400, json={"clip": info["id"], "keyframes": "0-9,30",
                                                                   "method": "interpolation", "map": "map.json"})
    assert message.startswith("map: expected a rig mapping object")
    a, b = rig.slice(0, 40), rig.slice(80, 135)
    r = client.post("/api/stitch", json={"clips": [{"motion": bvh_text(a)}, {"motion": bvh_text(b)}],
                                         "transition": 12, "method": "interpolation", "reference_frame": 0})
    assert r.status_code == 200, r.text
    got = read_bvh_text(r.json()["motion"]["bvh"], "out")
    assert got.skeleton.names == rig.skeleton.names and got.num_frames == 40 + 12 + 55
    assert np.abs(global_positions(got)[:40] - global_positions(a)).max() / height <= 1e-4
