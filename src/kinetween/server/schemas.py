"""The JSON bodies of ``kinetween serve`` (pydantic models: FastAPI turns them into the OpenAPI schema).

Field names are the library's keyword names (``num_samples``, ``num_inference_steps``, ``start_frame``...), so an
error message that names a parameter names the JSON key. Types are strict (``"5"`` is not an integer); ranges are
checked by the library, with its messages.
"""

from __future__ import annotations

from typing import Literal, Union

from pydantic import BaseModel, ConfigDict, Field, SkipValidation, StrictBool, StrictFloat, StrictInt, StrictStr

from kinetween.config import STITCH_CONTEXT

Frames = Union[list[StrictInt], StrictStr]  # [0, 1, 40] or "0-9,40"
# Constraints are typed here for the schema and checked by the library (jobs.job_joints, api.path_from_rows), whose
# one-line messages name the key, the frame and the row ("joints: frame 40: unknown joint group 'lgs'; ...").
Joints = SkipValidation[Union[dict[str, Union[list[str], str]], str]]  # {"40": ["legs", "root"]} or "40:legs,root"
PathRows = SkipValidation[list[list[float]]]  # [[frame, x, z], ...] or [[frame, x, z, yaw_deg], ...]


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ClipUpload(_Body):
    bvh: StrictStr = Field(description="the BVH file's text")
    name: StrictStr | None = Field(None, description="a label for lists and messages (e.g. the file name); never a "
                                   "path")


class ClipInfo(BaseModel):
    id: str
    name: str
    source: Literal["shipped", "upload"]
    frames: int
    fps: float
    duration_s: float
    joints: int
    matches_model: bool = Field(description="same joint names and hierarchy as the model's skeleton")
    maps_onto_model: bool = Field(True, description="the model can take it: on its skeleton, or another rig whose "
                                  "joints map onto the model's body (it is retargeted there and back)")
    rig_error: str | None = Field(None, description="when it does not map: why (the body part not found)")


class ClipList(BaseModel):
    clips: list[ClipInfo]


class Skeleton(BaseModel):
    names: list[str]
    parents: list[int] = Field(description="index of each joint's parent, -1 for the root")
    trajectory_joint: int = Field(0, description="the joint that carries the motion's trajectory (the first whose "
                                  "translation moves); joints before it are static and the editor leaves them out")


class MotionOut(BaseModel):
    frames: int
    fps: float
    bvh: str | None = Field(None, description="the motion as a BVH file on the input's skeleton")
    positions: list[list[list[float]]] | None = Field(
        None, description="world joint positions (frames, joints, 3) in the file's units, for display")


class RigMap(BaseModel):
    body: dict[str, list[str]] = Field(description="each body joint of the model -> the rig's joints on it, in "
                                       "parent order (several: a split spine, a twist bone); absent: the rig lacks it")
    unmapped: list[str] = Field(description="the rig's joints outside the body (fingers, props): interpolated "
                                "between the key poses")
    notes: list[str] = Field([], description="what was doubtful when the mapping was detected")


class ClipData(ClipInfo):
    skeleton: Skeleton
    rig: RigMap | None = Field(None, description="the clip's joints mapped onto the model's body (as `kinetween "
                               "map` prints it), when they map; the editor finds sides and limbs from it")
    motion: MotionOut


class _Sampling(_Body):
    seed: StrictInt = 0
    sampler: StrictStr | None = Field(None, description="ddim, ddpm, paper or dpmsolver (default: the library's)")
    num_inference_steps: StrictInt | None = Field(None, description="sampling steps; 0 = all of the model's")
    eta: StrictFloat | StrictInt | None = Field(None, description="DDIM stochasticity")
    noise_scale: StrictFloat | StrictInt | None = Field(None, description="scale of the starting noise (temperature)")
    plant_feet: StrictBool | None = Field(None, description="hold still the feet the sample plants (default: the "
                                          "library's, on; the CLI's --no-plant-feet is false)")
    smooth_keys: StrictBool | None = Field(None, description="pass each key pose as smoothly as the motion around it "
                                           "(default: the library's, on; the CLI's --no-smooth-keys is false)")
    include_positions: StrictBool = Field(True, description="return joint positions for display")
    include_bvh: StrictBool = Field(True, description="return the BVH text")


class InbetweenRequest(_Sampling):
    clip: StrictStr | None = Field(None, description="id of a clip on this server (GET /api/clips)")
    motion: StrictStr | None = Field(None, description="BVH text, instead of a clip id")
    keyframes: Frames | None = Field(None, description="output frames whose key poses are taken from the motion "
                                     "resampled to the model's fps from start_frame (the CLI's --clip form)")
    start_frame: StrictInt = Field(0, description="source frame of the motion that is output frame 0 (with "
                                   "keyframes or pose_frames)")
    at: Frames | None = Field(None, description="output frame of each key pose: of every frame of the motion (the "
                              "CLI's --poses form), or of each of pose_frames")
    pose_frames: Frames | None = Field(None, description="with at: the frames (at the model's fps from start_frame) "
                                       "whose poses are placed at the frames in at (retimed key poses)")
    length: StrictInt | None = Field(None, description="output frames (default: up to the last key frame)")
    num_samples: StrictInt = 1
    method: Literal["model", "interpolation", "zero-velocity"] = "model"
    blend_frames: StrictInt | None = None
    joints: Joints | None = Field(None, description="the joint groups some key poses constrain (others are "
                                  "generated): {\"40\": [\"legs\", \"root\"]} or \"40:legs,root;45-47:arms\", frames "
                                  "as in keyframes / at; unlisted keys stay whole poses, and one must (GET "
                                  "/api/joint-groups lists the groups)")
    path: PathRows | None = Field(None, description="a root path to follow: rows [frame, x, z] or [frame, x, z, "
                                  "yaw_deg] (the CLI's --path file): output frames, x and z in the clip's units and "
                                  "world frame, yaw in degrees about +Y (0 = facing +Z)")
    path_clip: StrictStr | None = Field(None, description="id of a clip whose root path is followed from output "
                                        "frame 0, at the model's fps (the CLI's --path-from)")
    path_facing: StrictBool | None = Field(None, description="with path_clip: follow its facing too (default true; "
                                           "false: the CLI's --path-no-facing)")
    fix_feet: StrictBool = Field(False, description="lock planted feet (the CLI's --fix-feet)")
    map: SkipValidation[dict] | None = Field(None, description="another rig's joint mapping onto the model's body "
                                             "(the JSON object `kinetween map CLIP --out map.json` writes; default: "
                                             "detected from the joint names and hierarchy)")
    reference_frame: StrictInt | None = Field(None, description="a frame of the (first) clip as its rig's reference "
                                              "pose (default: its rest pose; the CLI's --reference-frame)")
    fps: StrictFloat | StrictInt | None = Field(None, description="return the motions resampled to this frame rate "
                                                "(the CLI's --fps); keyframes, at and length still count frames at "
                                                "the model's fps")


class InbetweenResponse(BaseModel):
    fps: float = Field(description="the motions' frame rate: the model's, or the request's fps")
    frames: int
    keyframes: list[int] = Field(description="output frames of the key poses at the model's fps, ascending")
    seed: int
    method: str
    sampler: str
    num_inference_steps: int | None
    noise_scale: float
    seconds: float = Field(description="time spent generating (model lock held), without parsing and encoding")
    warnings: list[str] = Field([], description="what the CLI would warn about, one line each (e.g. a key pose far "
                                "from the path: the key pose is kept)")
    skeleton: Skeleton
    motions: list[MotionOut]


class ClipRef(_Body):
    clip: StrictStr | None = Field(None, description="id of a clip on this server")
    motion: StrictStr | None = Field(None, description="BVH text, instead of an id")


class StitchRequest(_Sampling):
    clips: list[ClipRef] = Field(description="two or more clips, joined in this order")
    transition: StrictInt = Field(description="new frames between consecutive clips, at the clips' frame rate")
    context: StrictInt = STITCH_CONTEXT
    keep_placement: StrictBool = False
    method: Literal["model", "interpolation", "crossfade", "zero-velocity"] = "model"
    map: SkipValidation[dict] | None = Field(None, description="another rig's joint mapping onto the model's body "
                                             "(the JSON object `kinetween map CLIP --out map.json` writes; default: "
                                             "detected from the joint names and hierarchy)")
    reference_frame: StrictInt | None = Field(None, description="a frame of the (first) clip as its rig's reference "
                                              "pose (default: its rest pose; the CLI's --reference-frame)")


class StitchResponse(BaseModel):
    fps: float
    frames: int
    transitions: list[list[int]] = Field(description="[first, last] frame of each generated transition")
    seed: int
    method: str
    seconds: float
    skeleton: Skeleton
    motion: MotionOut


class ConvertRequest(_Body):
    clip: StrictStr | None = None
    motion: StrictStr | None = Field(None, description="BVH text, instead of a clip id")
    format: Literal["bvh", "glb", "gltf"] = "glb"
    name: StrictStr | None = Field(None, description="file name for the download")


class Error(BaseModel):
    error: str = Field(description="one line, naming the parameter, file, line or frame at fault")


class Limits(BaseModel):
    upload_bytes: int
    max_clips: int
    max_samples: int
    max_output_frames: int
    max_response_joint_frames: int = Field(0, description="frames x joints x motions one response may hold (after "
                                           "resampling to the asked fps)")
    max_work: int = Field(0, description="windows x denoising steps x samples one request may take")
    max_stitch_clips: int = 0


class ModelInfo(BaseModel):
    checkpoint: str
    parameters: int
    fps: float
    window: int
    max_keyframes: int
    trajectory_joint: str
    skeleton: Skeleton


class Version(BaseModel):
    kinetween: str
    model: ModelInfo
    samplers: list[str]
    defaults: dict
    limits: Limits


class JointGroup(BaseModel):
    name: str = Field(description="the name used in joints (case-insensitive; a joint's own name works too)")
    joints: list[str] = Field(description="the joints of the model's skeleton it keys")


class JointGroups(BaseModel):
    groups: list[JointGroup] = Field(description="\"all\" (a whole pose) first")


class Health(BaseModel):
    status: Literal["ok"]
    version: str
    uptime_s: float
    requests: int = Field(description="generation requests answered so far")
    running: bool = Field(False, description="a job has the model now")
    queued: int = Field(0, description="jobs waiting for the model")


class JobRequest(_Body):
    kind: Literal["inbetween", "stitch"]
    request: dict = Field(description="the body of POST /api/inbetween or POST /api/stitch")


class JobQueued(BaseModel):
    id: str
    status: Literal["queued"]
    position: int = Field(description="jobs ahead of this one (the running one included)")


class JobState(BaseModel):
    id: str
    kind: Literal["inbetween", "stitch"]
    status: Literal["queued", "running", "done", "failed", "cancelled"]
    position: int = Field(description="jobs ahead of this one; 0 when running or finished")
    done: int = Field(description="denoising steps of windows done (windows x steps)")
    total: int = Field(description="denoising steps of windows in all")
    error: str | None = Field(None, description="why the job failed, one line")
