"""What the server's API tests share (test_server.py, test_server_inbetween.py, test_server_constraints.py,
test_server_stitch.py, test_server_rig.py): two shipped clips by id, a clip on a skeleton that does not map onto the
model's body, the key poses of a shipped clip at the model's rate, and the check that a refused request answers its
status with a one-line message and changes nothing on the server."""

from __future__ import annotations

from conftest import FIXTURES
from kinetween.data.bvh import load_bvh
from kinetween.data.kinematics import global_positions
from kinetween.server.clips import SHIPPED_CLIPS

WALK, RUN = "dataset-1_walk_happy_002", "dataset-2_run_active_001"
OTHER_SKELETON = (FIXTURES / "synthetic_root_positions.bvh").read_text()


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


def _keyed_positions(clip: str, fps: float = 15.0):
    return global_positions(load_bvh(SHIPPED_CLIPS / f"{clip}.bvh").resample(fps))

