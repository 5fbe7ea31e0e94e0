"""The server on a clip of another rig (a Mixamo-named, Z-up, metre rig from tests/test_retarget.py), in-process:
uploaded, listed as mapping onto the model with its detected mapping, in-betweened and stitched on its own skeleton
with every key pose kept, and a bad rig mapping refused with one line naming it."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from kinetween.data.bvh import bvh_text, load_bvh, read_bvh_text  # noqa: E402
from kinetween.data.kinematics import global_positions  # noqa: E402
from kinetween.server.clips import SHIPPED_CLIPS  # noqa: E402
from server_helpers import WALK, refused  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")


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
