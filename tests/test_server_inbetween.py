"""``POST /api/inbetween`` in-process (FastAPI's TestClient): the key-frame, retimed and BVH-text forms keep their
key poses; the answer is the BVH text `kinetween inbetween` writes for the same arguments (``fps`` included); and
every bad request is refused with the CLI's one-line message (the parameter named as in the JSON) and changes
nothing on the server."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from conftest import run_cli  # noqa: E402
from kinetween.data.bvh import bvh_text, load_bvh, read_bvh_text  # noqa: E402
from kinetween.data.kinematics import global_positions  # noqa: E402
from kinetween.server.clips import SHIPPED_CLIPS  # noqa: E402
from server_helpers import OTHER_SKELETON, RUN, WALK, _keyed_positions, refused  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")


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
