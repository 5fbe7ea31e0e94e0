"""Tests for kinetween.gltf: the .glb read back with pygltflib and posed by an independent reader."""

import warnings
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest
from scipy.spatial.transform import Rotation

from kinetween.api import save_motion
from kinetween.cli import main
from kinetween.data.amass import NeutralSkeletonWarning, load_amass
from kinetween.data.bvh import load_bvh
from kinetween.data.kinematics import global_positions
from kinetween.errors import GLTFError
from kinetween.gltf import save_gltf

REAL = Path(__file__).parent / "fixtures" / "real"
CLIP = REAL / "dataset-1_kick_normal_001.bvh"
_DTYPES = {gl.FLOAT: np.float32, gl.UNSIGNED_SHORT: np.uint16, gl.UNSIGNED_INT: np.uint32}
_WIDTH = {gl.SCALAR: 1, gl.VEC3: 3, gl.VEC4: 4, gl.MAT4: 16}


def read_accessor(g: gl.GLTF2, i: int) -> np.ndarray:
    acc = g.accessors[i]
    view = g.bufferViews[acc.bufferView]
    n = _WIDTH[acc.type]
    offset = view.byteOffset + (acc.byteOffset or 0)
    return np.frombuffer(g.binary_blob(), _DTYPES[acc.componentType], acc.count * n, offset).reshape(acc.count, n)


def gltf_world_positions(path):
    """(T, J, 3) joint world positions, (T,) sample times and joint names, from the file's nodes and animation
    (scipy for the rotations, 4x4 transforms walked from the scene's roots)."""
    g = gl.GLTF2().load(str(path))
    anim = g.animations[0]
    times = read_accessor(g, anim.samplers[0].input)[:, 0]
    T = len(times)
    trs = {j: {"translation": np.tile(n.translation or [0, 0, 0], (T, 1)),
               "rotation": np.tile(n.rotation or [0, 0, 0, 1], (T, 1))} for j, n in enumerate(g.nodes)}
    for ch in anim.channels:
        sampler = anim.samplers[ch.sampler]
        assert sampler.interpolation == "LINEAR"
        np.testing.assert_array_equal(read_accessor(g, sampler.input)[:, 0], times)
        trs[ch.target.node][ch.target.path] = read_accessor(g, sampler.output).astype(np.float64)
    joints = g.skins[0].joints
    world = {}

    def walk(j, parent):
        local = np.tile(np.eye(4), (T, 1, 1))
        local[:, :3, :3] = Rotation.from_quat(trs[j]["rotation"]).as_matrix()  # scipy is XYZW too
        local[:, :3, 3] = trs[j]["translation"]
        world[j] = local if parent is None else parent @ local
        for c in g.nodes[j].children or []:
            walk(c, world[j])

    for root in g.scenes[g.scene].nodes:
        walk(root, None)
    positions = np.stack([world[j][:, :3, 3] for j in joints], axis=1)
    return positions, times, [g.nodes[j].name for j in joints], g


def test_real_clip_round_trip_of_world_positions(tmp_path):
    m = load_bvh(CLIP)
    save_gltf(m, tmp_path / "kick.glb")
    got, times, names, g = gltf_world_positions(tmp_path / "kick.glb")
    assert names == list(m.skeleton.names)
    np.testing.assert_allclose(times, np.arange(m.num_frames) / m.fps, atol=1e-6)
    err = np.abs(got - global_positions(m) / 100).max()  # cm -> m
    assert err < 1e-4, err
    # Only the moving translation (Hips) is animated; every joint has a rotation channel.
    paths = [(g.nodes[c.target.node].name, c.target.path) for c in g.animations[0].channels]
    assert [n for n, p in paths if p == "translation"] == ["Hips"]
    assert sum(p == "rotation" for _, p in paths) == m.skeleton.num_joints
    # The rest pose is the first frame's local positions in metres, and the inverse bind matrices undo it.
    np.testing.assert_allclose([g.nodes[j].translation for j in range(len(names))], m.local_positions[0] / 100,
                               atol=1e-6)
    ibm = read_accessor(g, g.skins[0].inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
    rest_world = np.zeros((len(names), 3))
    for j, p in enumerate(m.skeleton.parents):
        rest_world[j] = (rest_world[p] if p >= 0 else 0) + m.local_positions[0, j] / 100
    np.testing.assert_allclose(ibm[:, :3, 3], -rest_world, atol=1e-6)
    np.testing.assert_allclose(ibm[:, :3, :3], np.broadcast_to(np.eye(3), ibm[:, :3, :3].shape), atol=0)


def test_amass_motion_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    T = 12
    poses = rng.normal(0, 0.4, (T, 156))
    trans = np.cumsum(rng.normal(0, 0.02, (T, 3)), axis=0)
    np.savez(tmp_path / "a.npz", poses=poses, trans=trans, mocap_framerate=np.array(60.0), betas=np.zeros(16),
             gender=np.array("male"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NeutralSkeletonWarning)
        m = load_amass(tmp_path / "a.npz")
    save_motion(m, tmp_path / "a.glb")  # the API dispatches on the suffix
    got, times, names, g = gltf_world_positions(tmp_path / "a.glb")
    assert np.abs(got - global_positions(m) / 100).max() < 1e-4
    assert times[-1] == pytest.approx((T - 1) / 60.0)
    # A skinned mesh (one box per bone) rides on the skin.
    mesh_nodes = [n for n in g.nodes if n.mesh is not None]
    assert len(mesh_nodes) == 1 and mesh_nodes[0].skin == 0
    joints0 = read_accessor(g, g.meshes[0].primitives[0].attributes.JOINTS_0)
    assert joints0.max() < len(names) and len(joints0) == 8 * (len(names) - 1)  # a box per non-root joint


def test_convert_cli_writes_glb(tmp_path, capsys):
    out = tmp_path / "walk.glb"
    assert main(["convert", str(REAL / "dataset-1_walk_happy_002.bvh"), str(out), "--fps", "15"]) == 0
    assert "wrote" in capsys.readouterr().out
    m = load_bvh(REAL / "dataset-1_walk_happy_002.bvh").resample(15)
    got, times, _, _ = gltf_world_positions(out)
    assert len(times) == m.num_frames
    assert np.abs(got - global_positions(m) / 100).max() < 1e-4
    assert out.read_bytes()[:4] == b"glTF"


def test_errors_and_nothing_written(tmp_path):
    m = load_bvh(CLIP).slice(0, 5)
    bad = m.with_frames(m.local_rotations, np.where(np.arange(5)[:, None, None] == 3, np.nan, m.local_positions))
    with pytest.raises(GLTFError, match=r"bad\.glb: motion has non-finite values"):
        save_gltf(bad, tmp_path / "bad.glb")
    with pytest.raises(GLTFError, match=r"written as \.glb \(binary\) or \.gltf"):
        save_gltf(m, tmp_path / "x.txt")
    assert list(tmp_path.iterdir()) == []
    assert main(["convert", str(CLIP), str(tmp_path / "no" / "such" / "dir" / "x.glb")]) == 0  # folders are made


def test_gltf_json_holds_the_same_document_as_the_glb(tmp_path):
    """``.gltf`` is written as glTF JSON with the buffer embedded (a data URI), the same scene as ``.glb``."""
    m = load_bvh(CLIP).slice(0, 20)
    save_motion(m, tmp_path / "a.glb")
    save_motion(m, tmp_path / "a.gltf")
    text = (tmp_path / "a.gltf").read_text()
    assert text.lstrip().startswith("{") and "data:application/octet-stream;base64," in text
    g = gl.GLTF2().load(str(tmp_path / "a.gltf"))
    g.convert_buffers(gl.BufferFormat.BINARYBLOB)
    glb = gl.GLTF2().load(str(tmp_path / "a.glb"))
    assert g.binary_blob() == glb.binary_blob()
    assert [n.name for n in g.nodes] == [n.name for n in glb.nodes]
    got, _, _, _ = gltf_world_positions(tmp_path / "a.glb")
    assert np.abs(got - global_positions(m) / 100).max() < 1e-4
