"""The JSON bodies of ``kinetween serve`` (pydantic models: FastAPI turns them into the OpenAPI schema).

Field names are the library's keyword names (``num_samples``, ``num_inference_steps``, ``start_frame``...), so an
error message that names a parameter names the JSON key. Types are strict (``"5"`` is not an integer); ranges are
checked by the library, with its messages.
"""

from __future__ import annotations

from typing import Literal, Union

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt, StrictStr

Frames = Union[list[StrictInt], StrictStr]  # [0, 1, 40] or "0-9,40"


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


class ClipData(ClipInfo):
    skeleton: Skeleton
    motion: MotionOut


class _Sampling(_Body):
    seed: StrictInt = 0
    sampler: StrictStr | None = Field(None, description="ddim, ddpm, paper or dpmsolver (default: the library's)")
    num_inference_steps: StrictInt | None = Field(None, description="sampling steps; 0 = all of the model's")
    eta: StrictFloat | StrictInt | None = Field(None, description="DDIM stochasticity")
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


class InbetweenResponse(BaseModel):
    fps: float
    frames: int
    keyframes: list[int] = Field(description="output frames of the key poses, ascending")
    seed: int
    method: str
    sampler: str
    num_inference_steps: int | None
    seconds: float = Field(description="time spent generating (model lock held), without parsing and encoding")
    skeleton: Skeleton
    motions: list[MotionOut]


class ClipRef(_Body):
    clip: StrictStr | None = Field(None, description="id of a clip on this server")
    motion: StrictStr | None = Field(None, description="BVH text, instead of an id")


class StitchRequest(_Sampling):
    clips: list[ClipRef] = Field(description="two or more clips, joined in this order")
    transition: StrictInt = Field(description="new frames between consecutive clips, at the clips' frame rate")
    context: StrictInt = 10
    keep_placement: StrictBool = False
    method: Literal["model", "interpolation", "crossfade", "zero-velocity"] = "model"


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


class Health(BaseModel):
    status: Literal["ok"]
    version: str
    uptime_s: float
    requests: int = Field(description="generation requests answered so far")
