"""The server's clips: the ones shipped with kinetween and the ones clients upload, held in memory.

A client never names a path: an upload is BVH text (its name is only a label, used in messages), parsed once
and kept as a Motion under a random id; the shipped clips are listed under their file stems. Nothing is
written to disk.
"""

from __future__ import annotations

import re
import secrets
import threading
from dataclasses import dataclass
from pathlib import Path

from kinetween.assets import CLIPS
from kinetween.data.bvh import load_bvh, read_bvh_text
from kinetween.data.motion import Motion
from kinetween.errors import KinetweenError, quote

SHIPPED_CLIPS = CLIPS
MAX_CLIPS = 64  # uploaded clips one server holds (each a parsed Motion: about 1 MB per minute at 30 fps)
_LABEL = re.compile(r"[^\w .+()\[\]-]")


class ClipNotFound(KinetweenError):
    """An id that names no clip of this server (HTTP 404)."""


class ClipStoreFull(KinetweenError):
    """The server holds MAX_CLIPS uploads already (HTTP 507)."""


@dataclass(frozen=True)
class Clip:
    id: str
    name: str
    source: str  # "shipped" or "upload"
    motion: Motion
    rig_error: str | None = None  # why the rig does not map onto the model's body (None: it does)
    mapping: object = None  # its RigMapping onto the model's body when it maps (data.rig_mapping), else None

    def info(self, model=None) -> dict:
        m = self.motion
        out = {"id": self.id, "name": self.name, "source": self.source, "frames": m.num_frames, "fps": m.fps,
               "duration_s": round(m.duration, 4), "joints": m.skeleton.num_joints}
        if model is not None:
            sk = model.skeleton
            out["matches_model"] = m.skeleton.names == sk.names and m.skeleton.parents == sk.parents
            out["maps_onto_model"] = out["matches_model"] or self.rig_error is None
            out["rig_error"] = None if out["matches_model"] else self.rig_error
        return out


def rig_mapping(motion: Motion):
    """(the clip's RigMapping onto the model's body, None) when its rig maps (detected from its names and
    hierarchy, as ``kinetween map`` does); else (None, the one-line reason)."""
    from kinetween.data.rig_mapping import detect_mapping
    from kinetween.errors import RetargetError

    try:
        return detect_mapping(motion.skeleton), None
    except RetargetError as err:
        return None, str(err)


def rig_error(motion: Motion) -> str | None:
    """None when the clip's rig maps onto the model's body; else the one-line reason."""
    return rig_mapping(motion)[1]


def make_clip(clip_id: str, name: str, source: str, motion: Motion) -> Clip:
    mapping, why = rig_mapping(motion)
    return Clip(clip_id, name, source, motion, why, mapping)


def clean_label(name, default: str = "upload.bvh") -> str:
    """A display name for an upload: printable, one line, at most 80 characters (it appears in messages)."""
    text = _LABEL.sub("_", str(name or "").strip())[:80].strip()
    return text or default


def check_servable(motion: Motion, label: str) -> None:
    """What would make a clip fail later, refused at upload with the messages /api/inbetween gives: values not
    finite or beyond ``api.POSITION_LIMIT``, or a clip larger than one response may be."""
    from kinetween.api import check_values
    from kinetween.server.limits import check_response

    check_values(motion, label)
    check_response(motion.num_frames, motion.skeleton.num_joints, 1, label)


class ClipStore:
    """Shipped clips (read once, lazily) and uploads; safe to use from several threads."""

    def __init__(self, shipped_dir=SHIPPED_CLIPS, max_clips: int = MAX_CLIPS):
        self._lock = threading.Lock()
        self._uploads: dict[str, Clip] = {}
        self._shipped: dict[str, Clip] | None = None
        self._shipped_dir = Path(shipped_dir)
        self.max_clips = max_clips

    def shipped(self) -> dict[str, Clip]:
        with self._lock:
            if self._shipped is None:
                files = sorted(self._shipped_dir.glob("*.bvh")) if self._shipped_dir.is_dir() else []
                self._shipped = {p.stem: make_clip(p.stem, p.name, "shipped", load_bvh(p)) for p in files}
            return self._shipped

    def list(self) -> list[Clip]:
        shipped = list(self.shipped().values())
        with self._lock:
            return shipped + list(self._uploads.values())

    def get(self, clip_id) -> Clip:
        clip_id = str(clip_id)
        clip = self.shipped().get(clip_id)
        if clip is None:
            with self._lock:
                clip = self._uploads.get(clip_id)
        if clip is None:
            raise ClipNotFound(f"clip: no clip with id {quote(clip_id)} on this server (GET /api/clips lists them)")
        return clip

    def add(self, bvh: str, name=None) -> Clip:
        """Parse ``bvh`` (raises BVHError naming ``name`` and the line) and keep it; nothing is kept on error."""
        label = clean_label(name)
        with self._lock:
            if len(self._uploads) >= self.max_clips:
                raise ClipStoreFull(f"clips: this server holds {self.max_clips} uploaded clips already; delete one "
                                    "(DELETE /api/clips/ID) first")
        from kinetween.server import limits

        if len(bvh) > limits.HEAVY_UPLOAD_CHARS:  # one large parse at a time
            with limits.HEAVY:
                motion = read_bvh_text(bvh, label)
        else:
            motion = read_bvh_text(bvh, label)
        check_servable(motion, label)
        clip = make_clip("upload-" + secrets.token_hex(6), label, "upload", motion)
        size = motion.num_frames * motion.skeleton.num_joints
        with self._lock:
            if len(self._uploads) >= self.max_clips:  # another upload took the last place while this one parsed
                raise ClipStoreFull(f"clips: this server holds {self.max_clips} uploaded clips already; delete one "
                                    "(DELETE /api/clips/ID) first")
            held = sum(c.motion.num_frames * c.motion.skeleton.num_joints for c in self._uploads.values())
            if held + size > limits.MAX_HELD_JOINT_FRAMES:
                raise ClipStoreFull(f"clips: {label} ({size:,} joint frames) with the {held:,} held already is more "
                                    f"than the {limits.MAX_HELD_JOINT_FRAMES:,} this server keeps; delete a clip "
                                    "(DELETE /api/clips/ID) first")
            self._uploads[clip.id] = clip
        return clip

    def delete(self, clip_id) -> None:
        clip = self.get(clip_id)
        if clip.source != "upload":
            raise KinetweenError(f"clip: {quote(clip.id)} is shipped with kinetween and cannot be deleted")
        with self._lock:
            self._uploads.pop(clip.id, None)
