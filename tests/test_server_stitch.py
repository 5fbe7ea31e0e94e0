"""``POST /api/stitch`` in-process (FastAPI's TestClient): two or three clips (ids or BVH text) joined by generated or
interpolated transitions, the first clip unchanged; bad requests and clips at different rates are refused with the
library's one-line message, nothing changed on the server."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from kinetween.data.bvh import bvh_text, load_bvh, read_bvh_text  # noqa: E402
from kinetween.data.kinematics import global_positions  # noqa: E402
from kinetween.server.clips import SHIPPED_CLIPS  # noqa: E402
from server_helpers import RUN, WALK, refused  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")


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
