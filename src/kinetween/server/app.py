"""The HTTP application of ``kinetween serve``: JSON endpoints over the library, and the editor's static files.

FastAPI (on Starlette, served by uvicorn) rather than bare Starlette: the request bodies are typed pydantic
models (``schemas.py``), from which FastAPI makes the OpenAPI schema (``/openapi.json``, browsable at ``/docs``)
and validates every request before a handler runs; with Starlette alone the schema would be hand-written and
could drift from the code. What it costs is start-up (pydantic and FastAPI import in about 0.3 s), paid once.

Every handler parses its input, calls one library function (``kinetween.api``) and encodes the result. Bad input
is a 4xx whose body is ``{"error": "<the library's one-line message>"}``, and nothing on the server changes.
The model is loaded once; handlers run in FastAPI's thread pool, and the model is used under one lock (torch
modules are not safe to call from several threads at once, and on a few CPU cores requests in parallel would
only compete for them): parsing and encoding of other requests go on while one generates.
"""

from __future__ import annotations

import asyncio
import threading
import time
import warnings
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException

from kinetween import __version__
from kinetween.data.bvh import bvh_text
from kinetween.errors import KinetweenError
from kinetween.config import MAX_OUTPUT_FRAMES, MAX_SAMPLES, SAMPLER_NAMES, STITCH_CONTEXT, SampleConfig
from kinetween.server import limits
from kinetween.server import schemas as S
from kinetween.server.clips import ClipNotFound, ClipStore, ClipStoreFull
from kinetween.server.inputs import file_stem, skeleton_json, source
from kinetween.server.jobs import JobNotFound, JobQueue

STATIC = Path(__file__).resolve().parent / "static"
MAX_UPLOAD_BYTES = 16 << 20  # a request body (BVH text inside JSON): about 25 minutes of a 22-joint clip at 30 fps
# The library's parameter names (KinetweenError.param) are the JSON fields (schemas.py), but for these.
FIELDS = {"path_from": "path_clip"}
_ERRORS = {"400": {"model": S.Error, "description": "bad input (the message names it)"},
           "404": {"model": S.Error, "description": "no such clip"},
           "413": {"model": S.Error, "description": "request body over the upload limit, or a response over "
                   "the response budget (GET /api/version: limits)"},
           "422": {"model": S.Error, "description": "a body that does not match the schema"}}


def one_line(message: str, limit: int = 1000) -> str:
    """The CLI's form of an error message: whitespace runs (newlines included) as one space, at most ``limit``."""
    message = " ".join(str(message).split())
    return message if len(message) <= limit else message[:limit - 3] + "..."


def error(status: int, message, close: bool = False) -> JSONResponse:
    """The answer to a refused request; ``close``: and the connection closed after it (a body not read)."""
    return JSONResponse({"error": one_line(message)}, status_code=status,
                        headers={"Connection": "close"} if close else None)


class BodyLimit:
    """ASGI middleware: a request body over ``limit`` bytes is refused with 413 before the application sees it,
    by its Content-Length or, for a chunked body, as soon as the bytes received pass the limit (the body is read
    here and handed on whole: the application would read all of it anyway)."""

    def __init__(self, app, limit: int, timeouts: limits.Timeouts = limits.TIMEOUTS):
        self.app, self.limit, self.timeouts = app, limit, timeouts

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        too_big = error(413, f"request body: more than the {self.limit:,} bytes this server accepts "
                        "(kinetween serve --max-upload-mb)", close=True)
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.limit):
            return await too_big(scope, receive, send)
        chunks, size = [], 0
        started = asyncio.get_running_loop().time()
        while True:
            try:
                message = await limits.receive_body(receive, started, size, self.timeouts)
            except (asyncio.TimeoutError, TimeoutError):
                t = self.timeouts
                return await error(408, f"request body: {size:,} bytes after {t.body_deadline(size):.0f} s, too "
                                   f"slow (at least {t.min_body_rate:,} bytes a second after "
                                   f"{t.body_grace_s:g} s)", close=True)(scope, receive, send)
            if message["type"] == "http.disconnect":
                return
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            if size > self.limit:
                return await too_big(scope, receive, send)
            if not message.get("more_body", False):
                break
        body, handed = b"".join(chunks), False

        async def replay():
            nonlocal handed
            if handed:
                return await receive()  # after the body: wait for the client to go
            handed = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)


class Server:
    """What the handlers share: the model and its lock, the clips, counters."""

    def __init__(self, model, checkpoint_label: str, clips: ClipStore, upload_bytes: int):
        self.model, self.checkpoint_label, self.clips = model, checkpoint_label, clips
        self.upload_bytes = upload_bytes
        self.lock = threading.Lock()
        self.started = time.time()
        self.requests = 0
        self.jobs = JobQueue()

    def generate(self, fn, warned: list | None = None):
        """Run ``fn()`` (a library call using the model) under the model lock, without autograd; returns
        (result, seconds spent in ``fn``). ``warned``: a list that gets the one-line messages of the warnings
        ``fn`` raises (what the CLI prints to stderr; caught under the lock, since ``catch_warnings`` changes
        process-wide state)."""
        import torch

        with self.lock:
            t0 = time.perf_counter()
            with torch.inference_mode(), warnings.catch_warnings(record=warned is not None) as caught:
                if warned is not None:
                    warnings.simplefilter("always")
                out = fn()
            seconds = time.perf_counter() - t0
            self.requests += 1
        if warned is not None:
            warned.extend(dict.fromkeys(one_line(w.message) for w in caught))
        return out, seconds


# --- the application ----------------------------------------------------------------------------------------

def create_app(model=None, *, checkpoint=None, clips: ClipStore | None = None,
               upload_bytes: int = MAX_UPLOAD_BYTES, hosts=None, token: str | None = None,
               timeouts: limits.Timeouts = limits.TIMEOUTS) -> FastAPI:
    """The server for ``model`` (default: ``load_model(checkpoint)``, the shipped model when None). ``hosts``: the
    Host names it answers (default: localhost's and the test client's); ``token``: needed on every request when
    given (``limits.Guard``); ``timeouts``: the body's (the head's are the protocol's: ``limits.uvicorn_config``)."""
    if model is None:
        from kinetween.api import load_model

        model = load_model(checkpoint)
    server = Server(model, str(checkpoint) if checkpoint is not None else "shipped", clips or ClipStore(),
                    upload_bytes)
    app = FastAPI(title="kinetween", version=__version__, description="Motion in-betweening and stitching: the "
                  "API of `kinetween serve` and its browser editor. Errors are {\"error\": \"one line\"}.")
    app.state.server = server
    app.add_middleware(BodyLimit, limit=upload_bytes, timeouts=timeouts)
    app.add_middleware(limits.Guard, hosts=(*limits.LOCAL_HOSTS, limits.TEST_HOST) if hosts is None else hosts,
                       token=token)
    _add_error_handlers(app)
    _add_info_routes(app, server)
    _add_clip_routes(app, server)
    _add_generation_routes(app, server)
    _add_file_routes(app, server)
    return app


def _add_error_handlers(app: FastAPI) -> None:
    """Every error is {"error": one line}: the library's (400, or 404 / 507 for the clip store), HTTP's, the
    schema's (422, naming the field)."""
    @app.exception_handler(KinetweenError)
    async def _library_error(request: Request, err: KinetweenError):
        status = 404 if isinstance(err, (ClipNotFound, JobNotFound)) else 507 if isinstance(err, ClipStoreFull) \
            else getattr(err, "http_status", 400)
        return error(status, err.named(FIELDS))

    @app.exception_handler(HTTPException)
    async def _http_error(request: Request, err: HTTPException):
        detail = err.detail if isinstance(err.detail, str) else "request refused"
        what = f"{request.method} {request.url.path}"
        return error(err.status_code, f"{what}: {detail.lower() if detail == 'Not Found' else detail}")

    @app.exception_handler(RequestValidationError)
    async def _schema_error(request: Request, err: RequestValidationError):
        first = err.errors()[0] if err.errors() else {"loc": ("body",), "msg": "invalid request"}
        loc = ".".join(str(p) for p in first.get("loc", ()) if p != "body") or "body"
        return error(422, f"{loc}: {first.get('msg', 'invalid value')}")



def _add_info_routes(app: FastAPI, server: Server) -> None:
    """Health, version (defaults, limits, the model), the model's joint groups."""
    @app.get("/api/health", response_model=S.Health)
    def health():
        return {"status": "ok", "version": __version__, "uptime_s": round(time.time() - server.started, 3),
                "requests": server.requests, **server.jobs.summary()}

    @app.get("/api/version", response_model=S.Version)
    def version():
        m = server.model
        d = SampleConfig()
        return {"kinetween": __version__, "samplers": list(SAMPLER_NAMES),
                "defaults": {"sampler": d.sampler, "num_inference_steps": d.num_inference_steps, "eta": d.eta,
                             "noise_scale": d.noise_scale, "blend_frames": d.blend_frames, "plant_feet": d.plant_feet,
                             "smooth_keys": d.smooth_keys,
                             "seed": 0, "num_samples": 1,
                             "context": STITCH_CONTEXT},
                "limits": {"upload_bytes": server.upload_bytes, "max_clips": server.clips.max_clips,
                           "max_samples": MAX_SAMPLES, "max_output_frames": MAX_OUTPUT_FRAMES,
                           "max_response_joint_frames": limits.MAX_RESPONSE_JOINT_FRAMES,
                           "max_work": limits.MAX_WORK, "max_stitch_clips": limits.MAX_STITCH_CLIPS},
                "model": {"checkpoint": server.checkpoint_label, "parameters": m.denoiser.num_parameters(),
                          "fps": m.fps, "window": m.window, "max_keyframes": m.max_keyframes,
                          "trajectory_joint": m.skeleton.names[m.layout.trajectory_joint],
                          "skeleton": skeleton_json(m.skeleton, m.layout.trajectory_joint)}}

    @app.get("/api/joint-groups", response_model=S.JointGroups)
    def joint_groups():
        """The named groups a key pose can constrain (``joints`` of /api/inbetween) on the model's skeleton."""
        from kinetween.api import joint_groups as groups

        return {"groups": [{"name": g, "joints": js} for g, js in groups(server.model).items()]}



def _add_clip_routes(app: FastAPI, server: Server) -> None:
    """The clip store: list, upload, get (as JSON or BVH), delete."""
    @app.get("/api/clips", response_model=S.ClipList)
    def list_clips():
        return {"clips": [c.info(server.model) for c in server.clips.list()]}

    @app.post("/api/clips", status_code=201, response_model=S.ClipInfo, responses=_ERRORS)
    def upload_clip(body: S.ClipUpload):
        return server.clips.add(body.bvh, body.name).info(server.model)

    @app.get("/api/clips/{clip_id}", response_model=S.ClipData, responses=_ERRORS)
    def get_clip(clip_id: str, fps: float | None = None, include_bvh: bool = True, include_positions: bool = True):
        """The clip with its joint positions for display; ``fps``: resampled to this rate first (the editor
        asks for the model's, so that its timeline counts output frames)."""
        from kinetween.api import check_fps, check_resample, resample
        from kinetween.server.jobs import streamed
        from kinetween.server.work import MotionBody

        clip = server.clips.get(clip_id)
        frames = clip.motion.num_frames
        if fps is not None:
            frames = limits.resampled_frames(frames, clip.motion.fps, check_fps(fps, "fps"))
            limits.check_response(frames, clip.motion.skeleton.num_joints, 1, f"fps={fps:g}")
            check_resample(clip.motion, fps, "fps", source=clip.name)

        def doc():  # made as the response is written (streamed: one large response at a time)
            motion = clip.motion if fps is None else resample(clip.motion, fps, "fps", source=clip.name)
            rig = None
            if clip.mapping is not None:
                rig = {"body": {b: list(g) for b, g in clip.mapping.body}, "unmapped": list(clip.mapping.unmapped),
                       "notes": list(clip.mapping.notes)}
            return {**clip.info(server.model), "skeleton": skeleton_json(motion.skeleton, motion.trajectory_joint()),
                    "rig": rig, "motion": MotionBody(motion, bvh=include_bvh, positions=include_positions)}

        return streamed(doc, frames * clip.motion.skeleton.num_joints)

    @app.get("/api/clips/{clip_id}/bvh", response_class=Response, responses=_ERRORS)
    def get_clip_bvh(clip_id: str):
        clip = server.clips.get(clip_id)
        name = file_stem(clip.name) + ".bvh"
        return Response(bvh_text(clip.motion), media_type="text/plain; charset=utf-8",
                        headers={"Content-Disposition": f'attachment; filename="{name}"'})

    @app.delete("/api/clips/{clip_id}", status_code=204, response_class=Response, responses=_ERRORS)
    def delete_clip(clip_id: str):
        server.clips.delete(clip_id)
        return Response(status_code=204)



def _add_generation_routes(app: FastAPI, server: Server) -> None:
    """In-betweening and stitching: the request built as the CLI builds it, run by the same library call."""
    @app.post("/api/inbetween", response_model=S.InbetweenResponse, responses=_ERRORS)
    async def inbetween(req: S.InbetweenRequest, request: Request):
        """Key poses from a motion (clip id or BVH text) in, ``num_samples`` generated motions out. Forms:
        ``keyframes`` (poses at those output frames of the motion from ``start_frame``), ``at`` alone (every
        frame of the motion is a key pose, placed at ``at``), ``pose_frames`` + ``at`` (retimed key poses).
        Constraints, as the CLI's: ``joints`` (partial-body keys), ``path`` or ``path_clip``, ``fix_feet``."""
        from kinetween.server.jobs import wait_for
        from kinetween.server.work import inbetween_work

        return await wait_for(request, server.jobs, await run_in_threadpool(inbetween_work, server, req))

    @app.post("/api/stitch", response_model=S.StitchResponse, responses=_ERRORS)
    async def stitch(req: S.StitchRequest, request: Request):
        """Two or more clips joined with ``transition`` generated frames between each pair (the CLI's stitch)."""
        from kinetween.server.jobs import wait_for
        from kinetween.server.work import stitch_work

        return await wait_for(request, server.jobs, await run_in_threadpool(stitch_work, server, req))



def _add_file_routes(app: FastAPI, server: Server) -> None:
    """Downloads in motion formats, the editor's page and static files."""
    @app.post("/api/convert", response_class=Response, responses=_ERRORS)
    def convert(req: S.ConvertRequest):
        """A motion (clip id or BVH text) as a file to download: ``bvh``, ``glb`` (binary glTF 2.0) or ``gltf``."""
        motion, label = source(server, req.clip, req.motion, "motion")
        stem = file_stem(req.name or label)
        if req.format == "bvh":
            body, media = bvh_text(motion).encode("utf-8"), "text/plain; charset=utf-8"
        else:
            from kinetween.gltf import gltf_bytes, gltf_json

            if req.format == "glb":
                body, media = gltf_bytes(motion, name=stem), "model/gltf-binary"
            else:
                body, media = gltf_json(motion, name=stem).encode("utf-8"), "model/gltf+json"
        return Response(body, media_type=media,
                        headers={"Content-Disposition": f'attachment; filename="{stem}.{req.format}"'})

    from kinetween.server.jobs import add_routes

    add_routes(app, server, _ERRORS)

    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
