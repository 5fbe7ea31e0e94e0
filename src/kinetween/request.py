"""The request every entry point builds for ``api.run_inbetween``: the CLI from its flags or a ``--jobs`` entry
(``jobs.job_request``), the server from a JSON body."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from kinetween.config import SampleConfig
from kinetween.diffusion.keyframes import frame_list
from kinetween.errors import KeyframeError, KinetweenError


@dataclass(frozen=True)
class InbetweenRequest:
    """One in-betweening request, built alike by the CLI (its flags, or a ``--jobs`` entry: ``jobs.job_request``)
    and the server (a JSON body), and run by ``run_inbetween``. Field names are the library's keyword names.

    Key poses come from ``clip`` at the output frames ``keyframes`` (its frame ``start_frame`` is output frame 0),
    or from ``poses``, every frame placed at ``at`` (with ``pose_frames``: those frames of ``poses`` at the
    model's fps from ``start_frame``). ``clip``, ``poses`` and ``path_from`` are Motions or motion files; ``path`` a
    RootPath, a CSV file or its rows; frame lists text ("0-9,40") or integers. ``fps``: the outputs resampled to
    this rate. ``map``: the mapping of another rig onto the model's body (a mapping file, its JSON object or a
    RigMapping; default detected when the clip is not on the model's skeleton); ``reference_frame``: a frame of the
    clip (or of ``poses``) as that rig's reference pose (``sampling.on_rig``). ``out``: where ``run_inbetween`` writes them (OUT_0 ... for several samples), all or nothing.
    ``label``: the prefix of its error messages ("job 2"); ``name``: the source's name in them."""

    clip: object = None
    keyframes: object = None
    start_frame: int = 0
    poses: object = None
    at: object = None
    pose_frames: object = None
    length: int | None = None
    num_samples: int = 1
    seed: int = 0
    config: SampleConfig = SampleConfig()
    method: str = "model"
    joints: object = None
    path: object = None
    path_from: object = None
    path_facing: bool = True
    fix_feet: bool = False
    map: object = None
    reference_frame: int | None = None
    fps: float | None = None
    out: object = None
    label: str | None = None
    name: str | None = None

    def frames(self) -> list[int]:
        """The output frames of the key poses."""
        if self.poses is not None:
            if self.at is None:
                raise KeyframeError("at: poses need at (the output frame of each pose)", param="at")
            return frame_list(self.at, "at")
        if self.clip is None:
            raise KinetweenError("inbetween: give clip with keyframes, or poses with at")
        if self.keyframes is None:
            raise KeyframeError("keyframes: a clip needs keyframes (the output frames of its key poses, e.g. 0-9,40)",
                                param="keyframes")
        return frame_list(self.keyframes, "keyframes")

    def outputs(self, previews=()) -> list[Path]:
        """The files it writes: OUT (one sample) or OUT_0 ... OUT_{n-1}, each with its ``previews`` (".gif")."""
        out = Path(self.out)
        paths = [out] if self.num_samples == 1 else [out.with_name(f"{out.stem}_{i}{out.suffix}")
                                                     for i in range(self.num_samples)]
        return [q for p in paths for q in [p, *(p.with_suffix(ext) for ext in previews)]]

    def inputs(self) -> list:
        return [v for v in (self.clip, self.poses, self.path, self.path_from, self.map) if isinstance(v, (str, Path))]


@dataclass(frozen=True)
class InbetweenResult:
    motions: list          # num_samples Motions (resampled to the request's fps)
    keyframes: list[int]   # the output frames of the key poses, at the model's fps
    paths: list[Path]      # the files written (none without ``out``)
