"""The constraints of ``POST /api/inbetween`` (issue 16) in-process: partial-body keys (joint groups), a root path
(rows or borrowed from a clip, with or without its facing) and planted feet each give the BVH text
`api.inbetween_clip` writes for the same arguments and are met to 1e-4 cm; together in the retimed form they match
`api.inbetween_poses`; ``/api/joint-groups`` lists the library's groups; and every bad constraint is refused with a
one-line message naming it, nothing changed on the server."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from kinetween.data.bvh import bvh_text, load_bvh, read_bvh_text  # noqa: E402
from kinetween.data.kinematics import global_positions  # noqa: E402
from kinetween.server.clips import SHIPPED_CLIPS  # noqa: E402
from server_helpers import OTHER_SKELETON, RUN, WALK, _keyed_positions, refused  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")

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
