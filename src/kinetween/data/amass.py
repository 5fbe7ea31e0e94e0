"""AMASS motions: ``load_amass(path.npz) -> Motion`` on the 22-joint SMPL body skeleton.

An AMASS file holds ``poses`` (T, 3 J) axis-angle per joint (J = 52 SMPL-H, 55 SMPL-X, 24 SMPL or 22 body joints;
the first 22 are the body in every model), ``trans`` (T, 3) metres, ``mocap_framerate`` (SMPL-H releases) or
``mocap_frame_rate`` (SMPL-X releases), ``betas`` and ``gender``. Hands, jaw and eyes are dropped.

Conventions of the result, chosen to match the shared BVH data:
- Y up. AMASS worlds are Z up: the root orientation and the translation are turned by -90 degrees about X.
  The body model's own frame is already Y up (it stands along +Y, faces +Z, its left is +X), so the other
  joints' offsets are used as they are.
- Centimetres (AMASS is metres): every position is multiplied by 100, so a BVH export sits beside the shared
  clips and ``save_gltf`` converts back to metres like any other motion.
- Rest joints come from the user's body-model file (``body_model=``: an SMPL-H / SMPL-X ``.npz`` with
  ``v_template``, ``shapedirs``, dense ``J_regressor``, ``kintree_table``) with the file's ``betas`` applied,
  or else from the approximate neutral SMPL table below (a ``NeutralSkeletonWarning`` says so). SMPL-family
  model files are licensed per user, so none ships with kinetween.
- The pelvis carries the trajectory: in SMPL the root rotates about the rest pelvis joint J0, so the pelvis
  sits at ``trans + J0`` (before the axis change). BVH channels: the pelvis "Xposition Yposition Zposition
  Zrotation Xrotation Yrotation", every other joint "Zrotation Xrotation Yrotation".
"""

from __future__ import annotations

import warnings
import zipfile
from pathlib import Path

import numpy as np

from kinetween.data.motion import Motion
from kinetween.data.rotations import axis_angle_to_quat, quat_multiply
from kinetween.data.skeleton import Skeleton
from kinetween.errors import AMASSError
from kinetween.fileio import MAX_FPS, MAX_JOINT_FRAMES, MIN_FPS, open_regular

__all__ = ["load_amass", "smpl_skeleton", "body_model_joints", "NeutralSkeletonWarning", "SMPL_JOINT_NAMES",
           "SMPL_PARENTS", "NEUTRAL_JOINTS_M"]

SMPL_JOINT_NAMES = ("pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
                    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
                    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist")
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
NUM_BODY_JOINTS = 22
POSE_JOINT_COUNTS = (22, 24, 52, 55)  # body only, SMPL, SMPL-H, SMPL-X: the body joints come first in each

# Rest joint positions of the neutral SMPL body at zero betas, metres, in the model frame (Y up, facing +Z,
# left = +X). Approximate (to about a centimetre): used only when no body-model file is given.
NEUTRAL_JOINTS_M = np.array([
    [-0.0018, -0.2233, 0.0282], [0.0677, -0.3147, 0.0214], [-0.0697, -0.3134, 0.0234],    # pelvis, hips
    [-0.0043, -0.1144, 0.0015], [0.1020, -0.6899, 0.0169], [-0.1060, -0.6962, 0.0150],    # spine1, knees
    [0.0026, 0.0203, 0.0026], [0.0884, -1.0879, -0.0266], [-0.0883, -1.0918, -0.0273],    # spine2, ankles
    [0.0028, 0.0738, 0.0280], [0.1192, -1.1426, 0.0845], [-0.1192, -1.1443, 0.0885],      # spine3, feet
    [-0.0002, 0.2871, -0.0148], [0.0779, 0.1958, -0.0050], [-0.0818, 0.1934, -0.0072],    # neck, collars
    [0.0051, 0.3538, 0.0364], [0.1722, 0.2251, -0.0149], [-0.1753, 0.2254, -0.0197],      # head, shoulders
    [0.4320, 0.2130, -0.0424], [-0.4289, 0.2118, -0.0434],                                # elbows
    [0.6813, 0.2222, -0.0435], [-0.6843, 0.2196, -0.0469],                                # wrists
])

M_TO_CM = 100.0
# -90 degrees about X: Z-up world -> Y-up world, (x, y, z) -> (x, z, -y).
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_Z_UP_TO_Y_UP_QUAT = np.array([-np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])  # XYZW of the same rotation

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")


class NeutralSkeletonWarning(UserWarning):
    """The motion was put on the built-in neutral SMPL skeleton (no body-model file was given)."""


def smpl_skeleton(joints_m: np.ndarray) -> Skeleton:
    """The 22-joint SMPL body skeleton in centimetres from rest joint positions (22, 3) in metres (model frame).

    The pelvis offset is its rest position; End Sites extend the leaves (head, wrists, toes) so that BVH
    importers give those bones a sensible length."""
    J = np.asarray(joints_m, dtype=np.float64) * M_TO_CM
    offsets = J.copy()
    offsets[1:] = J[1:] - J[list(SMPL_PARENTS[1:])]
    names = SMPL_JOINT_NAMES
    # Head up, hands continuing the forearm, toes forward (the SMPL "foot" joint is at the ball of the foot).
    end_sites = {names.index("head"): np.array([0.0, 10.0, 0.0]),
                 names.index("left_wrist"): 0.4 * offsets[names.index("left_wrist")],
                 names.index("right_wrist"): 0.4 * offsets[names.index("right_wrist")],
                 names.index("left_foot"): np.array([0.0, 0.0, 5.0]),
                 names.index("right_foot"): np.array([0.0, 0.0, 5.0])}
    channels = (ROOT_CHANNELS,) + (JOINT_CHANNELS,) * (NUM_BODY_JOINTS - 1)
    return Skeleton(names, SMPL_PARENTS, offsets, channels, end_sites)


MAX_NPZ_MEMBERS = 1024
MAX_ARRAY_BYTES = 1 << 30  # one array of an .npz (an SMPL-X model's largest is ~0.3 GB)
POSE_LIMIT = 1e6  # |axis-angle| in radians
TRANS_LIMIT_M = 1e5  # |translation| in metres (1e7 cm, the limit kinetween works with)


def _load_npz(path: Path, keys, stream=None) -> dict:
    """The arrays ``keys`` of an ``.npz`` (the others are not read), each one's size read from its ``.npy`` header
    and checked before it is loaded: a small file that declares a huge array (a zip bomb) is an error, not an
    allocation. An object array (it would need pickle, which is refused) comes back as None."""
    from numpy.lib import format as npy

    try:
        fh = open_regular(path) if stream is None else stream
    except FileNotFoundError:
        raise AMASSError(path, None, "no such file") from None
    except OSError as err:
        raise AMASSError(path, None, f"cannot read file: {err.strerror or err}") from None
    try:
        zf = zipfile.ZipFile(fh)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        fh.close()
        raise AMASSError(path, None, f"not a readable .npz file: {str(err)[:200]}") from None
    out = {}
    with fh, zf:
        infos = zf.infolist()
        if len(infos) > MAX_NPZ_MEMBERS:
            raise AMASSError(path, None, f"not an AMASS .npz ({len(infos)} arrays)")
        members = {}
        for info in infos:
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            members.setdefault(name, info)
        for key in keys:
            info = members.get(key)
            if info is None:
                continue
            try:
                with zf.open(info) as f:
                    version = npy.read_magic(f)
                    if version == (1, 0):
                        shape, fortran, dtype = npy.read_array_header_1_0(f)
                    elif version in ((2, 0), (3, 0)):
                        shape, fortran, dtype = npy.read_array_header_2_0(f)
                    else:
                        raise ValueError(f"unsupported .npy version {version}")
                    if dtype.hasobject:
                        out[key] = None
                        continue
                    nbytes = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
                    if nbytes > MAX_ARRAY_BYTES or nbytes > info.file_size:
                        raise AMASSError(path, key, f"declares {shape} {dtype} ({nbytes / 1e9:.3g} GB); "
                                                    f"{'larger than kinetween reads' if nbytes > MAX_ARRAY_BYTES else 'more than the file holds'}")
                with zf.open(info) as f:
                    out[key] = npy.read_array(f, allow_pickle=False)
            except AMASSError:
                raise
            except (OSError, ValueError, EOFError, TypeError, zipfile.BadZipFile, RuntimeError) as err:
                raise AMASSError(path, key, f"unreadable array ({str(err)[:200]})") from None
            except Exception as err:  # zlib.error and the like from a corrupt member
                raise AMASSError(path, key, f"unreadable array ({type(err).__name__}: {str(err)[:200]})") from None
    return out


def _get(data: dict, path: Path, *keys: str, required: bool = True):
    for k in keys:
        if k in data:
            if data[k] is None:
                raise AMASSError(path, k, "stored as a Python object array (needs pickle, which is refused); "
                                          "save it as a plain numeric array")
            return k, data[k]
    if required:
        also = f" (also tried {', '.join(map(repr, keys[1:]))})" if keys[1:] else ""
        raise AMASSError(path, keys[0], "missing" + also)
    return None, None


def _numeric(value, path: Path, key: str, shape_desc: str, ndim: int | None = None) -> np.ndarray:
    if not np.issubdtype(np.asarray(value).dtype, np.number):
        raise AMASSError(path, key, f"expected numbers, got dtype {np.asarray(value).dtype}")
    a = np.asarray(value, dtype=np.float64)
    if ndim is not None and a.ndim != ndim:
        raise AMASSError(path, key, f"expected shape {shape_desc}, got {a.shape}")
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise AMASSError(path, key, f"non-finite value at index {tuple(int(i) for i in bad)}")
    return a


def body_model_joints(model_path, betas=None) -> np.ndarray:
    """(22, 3) rest joints in metres from an SMPL-H / SMPL-X ``.npz`` body model: J = J_regressor @ (v_template +
    shapedirs[..., :B] @ betas[:B]), B the betas both have. The model's kinematic tree must be SMPL's."""
    path = Path(model_path)
    data = _load_npz(path, ("v_template", "J_regressor", "kintree_table", "shapedirs"))
    _, v_template = _get(data, path, "v_template")
    v_template = _numeric(v_template, path, "v_template", "(V, 3)", 2)
    V = len(v_template)
    if v_template.shape[1] != 3:
        raise AMASSError(path, "v_template", f"expected shape (V, 3), got {v_template.shape}")
    _, regressor = _get(data, path, "J_regressor")
    regressor = _numeric(regressor, path, "J_regressor", f"(J, {V})", 2)
    if regressor.shape[1] != V or regressor.shape[0] < NUM_BODY_JOINTS:
        raise AMASSError(path, "J_regressor", f"expected shape (J >= 22, {V}), got {regressor.shape}")
    _, kintree = _get(data, path, "kintree_table")
    kintree = np.asarray(kintree)
    if not np.issubdtype(kintree.dtype, np.integer):
        kintree = _numeric(kintree, path, "kintree_table", "(2, J)")
        if not (kintree == np.round(kintree)).all() or np.abs(kintree).max(initial=0) > 2**31:
            raise AMASSError(path, "kintree_table", "expected joint indices")
    if kintree.ndim != 2 or kintree.shape[0] != 2 or kintree.shape[1] < NUM_BODY_JOINTS:
        raise AMASSError(path, "kintree_table", f"expected shape (2, J >= 22), got {kintree.shape}")
    parents = tuple(int(p) for p in kintree[0, 1:NUM_BODY_JOINTS])
    if parents != SMPL_PARENTS[1:]:
        raise AMASSError(path, "kintree_table", f"body joints' parents {parents} are not SMPL's {SMPL_PARENTS[1:]}")
    vertices = v_template
    if betas is not None and len(betas):
        _, shapedirs = _get(data, path, "shapedirs")
        shapedirs = _numeric(shapedirs, path, "shapedirs", f"({V}, 3, B)", 3)
        if shapedirs.shape[:2] != (V, 3):
            raise AMASSError(path, "shapedirs", f"expected shape ({V}, 3, B), got {shapedirs.shape}")
        n = min(len(betas), shapedirs.shape[2])
        vertices = v_template + shapedirs[..., :n] @ np.asarray(betas[:n], dtype=np.float64)
    with np.errstate(all="ignore"):
        joints = (regressor @ vertices)[:NUM_BODY_JOINTS]
    if not (np.abs(joints) <= 1e3).all():
        raise AMASSError(path, None, "the body model's rest joints are not finite or beyond 1 km (check betas and "
                                     "shapedirs)")
    return joints


def load_amass(path, body_model=None, *, stream=None) -> Motion:
    """An AMASS ``.npz`` as a Motion (T, 22 joints), Y up, centimetres, at the file's frame rate.

    ``body_model``: an SMPL-H / SMPL-X ``.npz`` body model of the subject's gender; its rest joints with the
    file's ``betas`` give the bone lengths. Without it the neutral SMPL skeleton is used (and ``betas`` are
    ignored), with a ``NeutralSkeletonWarning``. Raises ``AMASSError`` naming the file and key at fault.
    ``stream``: an open binary, seekable stream to read instead of the file (a zip archive's member); ``path``
    then only names it.
    """
    path = Path(path)
    data = _load_npz(path, ("poses", "trans", "mocap_framerate", "mocap_frame_rate", "betas"), stream)
    _, poses = _get(data, path, "poses")
    if np.ndim(poses) >= 1 and len(poses) * NUM_BODY_JOINTS > MAX_JOINT_FRAMES:
        raise AMASSError(path, "poses", f"{len(poses)} frames is more than kinetween reads "
                                        f"({MAX_JOINT_FRAMES // NUM_BODY_JOINTS:,} frames of {NUM_BODY_JOINTS} joints)")
    poses = _numeric(poses, path, "poses", "(T, 3 J)")
    if np.abs(poses).max(initial=0.0) > POSE_LIMIT:
        raise AMASSError(path, "poses", f"a rotation beyond {POSE_LIMIT:g} radians at frame "
                                        f"{int(np.argwhere(np.abs(poses) > POSE_LIMIT)[0][0])}")
    if poses.ndim == 3 and poses.shape[2] == 3:  # (T, J, 3) is accepted too
        poses = poses.reshape(len(poses), -1)
    if poses.ndim != 2 or poses.shape[1] not in [3 * j for j in POSE_JOINT_COUNTS] or len(poses) == 0:
        raise AMASSError(path, "poses",
                         f"expected shape (T >= 1, 3 J) with J in {POSE_JOINT_COUNTS}, got {poses.shape}")
    T = len(poses)
    _, trans = _get(data, path, "trans")
    trans = _numeric(trans, path, "trans", f"({T}, 3)")
    if trans.shape != (T, 3):
        raise AMASSError(path, "trans", f"expected shape ({T}, 3) to match 'poses', got {trans.shape}")
    if np.abs(trans).max(initial=0.0) > TRANS_LIMIT_M:
        raise AMASSError(path, "trans", f"a translation beyond {TRANS_LIMIT_M:g} m at frame "
                                        f"{int(np.argwhere(np.abs(trans) > TRANS_LIMIT_M)[0][0])}")
    fps_key, fps = _get(data, path, "mocap_framerate", "mocap_frame_rate")
    fps = _numeric(fps, path, fps_key, "()")
    if fps.size != 1 or not MIN_FPS <= float(fps.reshape(())) <= MAX_FPS:
        raise AMASSError(path, fps_key, f"expected one frame rate from {MIN_FPS:g} to {MAX_FPS:g}, got "
                                        f"{fps.reshape(-1)[:3]}")
    fps = float(fps.reshape(()))

    if body_model is not None:
        key, betas = _get(data, path, "betas")
        betas = _numeric(betas, path, key, "(B,)").reshape(-1)
        joints_m = body_model_joints(body_model, betas)
    else:
        warnings.warn(f"{path}: no body model given; using the neutral SMPL skeleton (betas ignored)",
                      NeutralSkeletonWarning, stacklevel=2)
        joints_m = NEUTRAL_JOINTS_M
    skeleton = smpl_skeleton(joints_m)

    axis_angle = poses[:, :3 * NUM_BODY_JOINTS].reshape(T, NUM_BODY_JOINTS, 3)
    rotations = axis_angle_to_quat(axis_angle)  # (T, J, 4) XYZW, each relative to its parent
    rotations[:, 0] = quat_multiply(np.tile(_Z_UP_TO_Y_UP_QUAT, (T, 1)), rotations[:, 0])
    positions = np.broadcast_to(skeleton.offsets, (T, NUM_BODY_JOINTS, 3)).copy()
    positions[:, 0] = ((trans + joints_m[0]) @ Z_UP_TO_Y_UP.T) * M_TO_CM
    return Motion(skeleton, fps, np.ascontiguousarray(rotations), positions)
