"""glTF 2.0 output: ``save_gltf(motion, path.glb)`` writes the skeleton as a skin and the motion as one animation.

What is written (a single binary ``.glb``, or with ``path.gltf`` the same as JSON with the buffer embedded as a
base64 data URI):
- one node per joint, in the skeleton's order and hierarchy, with the rest pose: translation = the joint's
  first-frame local position (its offset, or its position channels), rotation = identity (the BVH zero pose);
- a skin over all joint nodes with its inverse bind matrices (the inverse of each joint's rest world transform);
- a small skinned mesh, one thin box per bone, so that viewers that show only meshes show the character and
  importers that look for a skinned mesh find one;
- one animation sampled at the motion's frame times (``k / fps`` seconds), LINEAR interpolation: a rotation
  channel per joint (XYZW quaternions, as kinetween and glTF both store them; signs made continuous so that the
  shortest-arc interpolation between samples is the intended one) and a translation channel for each joint
  whose translation moves (in the shared data, the hips).

Units: glTF is metres and Y up. kinetween motions are centimetres and Y up (the shared BVH data and the AMASS
reader), so positions are scaled by ``scale=0.01`` by default; pass ``scale=1.0`` for a motion in metres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib as gl

from kinetween.data.kinematics import forward_kinematics
from kinetween.data.motion import Motion
from kinetween.data.rotations import quat_fix_sign_flips
from kinetween.errors import GLTFError, write_reason
from kinetween.fileio import write_bytes_atomic, write_text_atomic

__all__ = ["save_gltf", "gltf_bytes", "gltf_json"]

CM_TO_M = 0.01
_MOVES_TOL = 1e-6  # a translation channel is written where a joint's translation spreads more than this (file units)


class _Blob:
    """The binary buffer: float32 / uint arrays appended as buffer views, each with one accessor."""

    def __init__(self):
        self.parts: list[bytes] = []
        self.size = 0
        self.views: list[gl.BufferView] = []
        self.accessors: list[gl.Accessor] = []

    def add(self, array: np.ndarray, kind: str, component: int, target: int | None = None,
            bounds: bool = False) -> int:
        data = np.ascontiguousarray(array).tobytes()
        pad = -self.size % 4
        self.parts.append(b"\0" * pad)
        self.size += pad
        self.views.append(gl.BufferView(buffer=0, byteOffset=self.size, byteLength=len(data), target=target))
        self.parts.append(data)
        self.size += len(data)
        flat = np.asarray(array).reshape(len(array), -1)
        self.accessors.append(gl.Accessor(
            bufferView=len(self.views) - 1, componentType=component, count=len(array), type=kind,
            min=flat.min(axis=0).tolist() if bounds else None, max=flat.max(axis=0).tolist() if bounds else None))
        return len(self.accessors) - 1

    def bytes(self) -> bytes:
        return b"".join(self.parts) + b"\0" * (-self.size % 4)


def _bone_boxes(rest_world: np.ndarray, parents, spread) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A thin box from each joint's parent to the joint, bound rigidly to the parent: (V, 3) positions, (F, 3)
    triangle indices, (V, 4) joint indices, (V, 4) weights. Joints at their parent's place get no box, nor do
    joints whose translation ``spread`` (J,) is a tenth of the bone or more (the trajectory joint: its link to
    a static root is no bone)."""
    bits = np.array([[x, y, z] for x in (0, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    # Two triangles per face of the box whose corners are indexed by the bits (x, y, z) above, wound outwards.
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    verts, tris, joints = [], [], []
    for j, p in enumerate(parents):
        length = np.linalg.norm(rest_world[j] - rest_world[p]) if p >= 0 else 0.0
        if length < 1e-6 or spread[j] >= 0.1 * length:
            continue
        u = (rest_world[j] - rest_world[p]) / length
        v = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
        v /= np.linalg.norm(v)
        w = np.cross(u, v)
        half = 0.08 * length  # thickness in proportion to the bone
        tris.append(faces + 8 * len(verts))
        verts.append(rest_world[p] + bits[:, :1] * length * u + bits[:, 1:2] * half * v + bits[:, 2:] * half * w)
        joints.append(p)
    if not verts:
        return (np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint32), np.zeros((0, 4), dtype=np.uint16),
                np.zeros((0, 4)))
    positions = np.concatenate(verts)
    joint_idx = np.zeros((len(positions), 4), dtype=np.uint16)
    joint_idx[:, 0] = np.repeat(joints, 8)
    weights = np.zeros((len(positions), 4))
    weights[:, 0] = 1.0
    return positions, np.concatenate(tris).astype(np.uint32), joint_idx, weights


def _gltf(motion: Motion, *, scale: float = CM_TO_M, name: str = "kinetween") -> "gl.GLTF2":
    if not np.isfinite(motion.local_rotations).all() or not np.isfinite(motion.local_positions).all():
        raise GLTFError("motion has non-finite values; refusing to write them as glTF")
    if not np.isfinite(scale) or np.abs(motion.local_positions).max(initial=0.0) * abs(scale) > 1e30:
        raise GLTFError("motion has translations too large for glTF's 32-bit floats; refusing to write them")
    sk = motion.skeleton
    J, T = sk.num_joints, motion.num_frames
    rest_t = motion.local_positions[0] * scale  # (J, 3) metres
    rest_world = forward_kinematics(np.tile([0.0, 0.0, 0.0, 1.0], (J, 1)), rest_t, sk.parents)[1]  # (J, 3)
    blob = _Blob()

    children: list[list[int]] = [[] for _ in range(J)]
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[p].append(j)
    nodes = [gl.Node(name=n, translation=rest_t[j].tolist(), children=children[j] or None)
             for j, n in enumerate(sk.names)]
    # Rest rotations are identity, so the inverse bind matrix only translates; glTF stores column-major.
    ibm = np.tile(np.eye(4), (J, 1, 1))
    ibm[:, :3, 3] = -rest_world
    ibm_acc = blob.add(ibm.transpose(0, 2, 1).astype(np.float32).reshape(J, 16), gl.MAT4, gl.FLOAT)
    skin = gl.Skin(name=name, joints=list(range(J)), skeleton=0, inverseBindMatrices=ibm_acc)

    spread = np.ptp(motion.local_positions, axis=0).max(axis=1) * scale  # (J,) metres
    meshes, scene_nodes = [], [0]
    positions, tris, joint_idx, weights = _bone_boxes(rest_world, sk.parents, spread)
    if len(positions):
        attrs = gl.Attributes(POSITION=blob.add(positions.astype(np.float32), gl.VEC3, gl.FLOAT, gl.ARRAY_BUFFER, True),
                              JOINTS_0=blob.add(joint_idx, gl.VEC4, gl.UNSIGNED_SHORT, gl.ARRAY_BUFFER),
                              WEIGHTS_0=blob.add(weights.astype(np.float32), gl.VEC4, gl.FLOAT, gl.ARRAY_BUFFER))
        index_acc = blob.add(tris.reshape(-1), gl.SCALAR, gl.UNSIGNED_INT, gl.ELEMENT_ARRAY_BUFFER)
        meshes.append(gl.Mesh(name=f"{name}_bones", primitives=[gl.Primitive(attributes=attrs, indices=index_acc)]))
        nodes.append(gl.Node(name=f"{name}_bones", mesh=0, skin=0))
        scene_nodes.append(len(nodes) - 1)

    times = np.arange(T, dtype=np.float64) / motion.fps
    time_acc = blob.add(times.astype(np.float32), gl.SCALAR, gl.FLOAT, bounds=True)  # input needs min/max
    rotations = quat_fix_sign_flips(motion.local_rotations, dim=0)  # (T, J, 4) XYZW, continuous signs
    rotations = rotations / np.linalg.norm(rotations, axis=-1, keepdims=True)
    samplers, channels = [], []
    for j in range(J):
        if spread[j] > _MOVES_TOL * scale:
            out = blob.add((motion.local_positions[:, j] * scale).astype(np.float32), gl.VEC3, gl.FLOAT)
            samplers.append(gl.AnimationSampler(input=time_acc, output=out, interpolation=gl.ANIM_LINEAR))
            channels.append(gl.AnimationChannel(sampler=len(samplers) - 1,
                                                target=gl.AnimationChannelTarget(node=j, path=gl.TRANSLATION)))
        out = blob.add(rotations[:, j].astype(np.float32), gl.VEC4, gl.FLOAT)
        samplers.append(gl.AnimationSampler(input=time_acc, output=out, interpolation=gl.ANIM_LINEAR))
        channels.append(gl.AnimationChannel(sampler=len(samplers) - 1,
                                            target=gl.AnimationChannelTarget(node=j, path=gl.ROTATION)))

    gltf = gl.GLTF2(asset=gl.Asset(version="2.0", generator="kinetween"), scene=0,
                    scenes=[gl.Scene(name=name, nodes=scene_nodes)], nodes=nodes, skins=[skin], meshes=meshes,
                    animations=[gl.Animation(name=name, samplers=samplers, channels=channels)],
                    accessors=blob.accessors, bufferViews=blob.views)
    data = blob.bytes()
    gltf.buffers = [gl.Buffer(byteLength=len(data))]
    gltf.set_binary_blob(data)
    return gltf


def gltf_bytes(motion: Motion, *, scale: float = CM_TO_M, name: str = "kinetween") -> bytes:
    """The ``.glb`` file contents for ``motion`` (see the module docstring)."""
    return b"".join(_gltf(motion, scale=scale, name=name).save_to_bytes())


def gltf_json(motion: Motion, *, scale: float = CM_TO_M, name: str = "kinetween") -> str:
    """The ``.gltf`` file contents for ``motion``: the same document as JSON, its buffer a base64 data URI."""
    import base64

    gltf = _gltf(motion, scale=scale, name=name)
    blob = gltf.binary_blob()
    gltf.buffers = [gl.Buffer(byteLength=len(blob), uri="data:application/octet-stream;base64,"
                              + base64.b64encode(blob).decode("ascii"))]
    gltf._glb_data = None
    return gltf.gltf_to_json()


def save_gltf(motion: Motion, path, *, scale: float = CM_TO_M) -> None:
    """Write ``motion`` as glTF 2.0: ``.glb`` binary, ``.gltf`` JSON (buffer embedded); positions times ``scale``
    (cm -> m by default); atomic. Raises GLTFError for non-finite values or a file that cannot be written."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".glb", ".gltf"):
        raise GLTFError(f"{path}: glTF is written as .glb (binary) or .gltf (JSON)")
    try:
        if ext == ".glb":
            data = gltf_bytes(motion, scale=scale, name=path.stem or "kinetween")
        else:
            text = gltf_json(motion, scale=scale, name=path.stem or "kinetween")
    except GLTFError as err:
        raise GLTFError(f"{path}: {err}") from None
    try:
        if ext == ".glb":
            write_bytes_atomic(path, data)
        else:
            write_text_atomic(path, text)
    except OSError as err:
        raise GLTFError(f"{path}: cannot write file: {write_reason(err)}") from None
