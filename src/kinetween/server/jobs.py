"""The job queue of ``kinetween serve``: one model, one worker, work done in turn, with progress and cancel.

Every generating request goes through it: ``POST /api/jobs`` (answered at once with the job's id and place in
the queue) and the synchronous ``POST /api/inbetween`` / ``/api/stitch`` (which wait for their job, and cancel it
when the client goes away). The worker hands each job a progress callback (``sampling/progress.py``) that records
``done`` of ``total`` and raises ``Cancelled`` once the job is cancelled, so a cancel takes effect at the next
denoising step. Finished jobs are kept for ``KEEP_S`` seconds, at most ``KEEP_JOBS`` of them, and their results
at most ``KEEP_JOINT_FRAMES`` in all (oldest dropped first).

The contract (the editor codes against it):
- ``POST /api/jobs`` ``{"kind": "inbetween" | "stitch", "request": {...}}`` -> 202 ``{"id", "status": "queued",
  "position"}``; the request is checked (input and budget) here, its errors as the synchronous endpoint's;
- ``GET /api/jobs/{id}`` -> ``{"id", "kind", "status", "position", "done", "total", "error"}``;
- ``GET /api/jobs/{id}/result`` -> the synchronous endpoint's JSON (200 when done; 409 otherwise);
- ``DELETE /api/jobs/{id}`` -> cancels (a finished job is forgotten); the job's state.
"""

from __future__ import annotations

import secrets
import threading
import time
import traceback
from collections import deque

from fastapi import Request

from kinetween.errors import KinetweenError
from kinetween.sampling.progress import Cancelled
from kinetween.server import schemas as S

KEEP_S = 15 * 60
KEEP_JOBS = 32
KEEP_JOINT_FRAMES = 2_000_000  # of the results of finished jobs, together
MAX_QUEUED = 64
FINISHED = ("done", "failed", "cancelled")


class JobNotFound(KinetweenError):
    """No job with that id (HTTP 404)."""


class QueueFull(KinetweenError):
    """MAX_QUEUED jobs wait already (HTTP 503)."""

    http_status = 503


class JobNotDone(KinetweenError):
    """The result of a job that has not finished (HTTP 409)."""

    http_status = 409


class Job:
    def __init__(self, kind: str, work, keep: bool):
        self.id = "job-" + secrets.token_hex(8)
        self.kind, self.work, self.keep = kind, work, keep
        self.status, self.done, self.total = "queued", 0, int(work.total)
        self.error: str | None = None
        self.exception: BaseException | None = None
        self.result: dict | None = None
        self.cancelled = threading.Event()
        self.finished = threading.Event()
        self.finished_at: float | None = None

    def progress(self, done: int, total: int) -> None:
        self.done, self.total = int(done), int(total)
        if self.cancelled.is_set():
            raise Cancelled(f"{self.id}: cancelled")


class JobQueue:
    """Jobs in the order they came, run one at a time on a worker thread (started with the first job)."""

    def __init__(self):
        self._cond = threading.Condition()
        self._queue: deque[Job] = deque()
        self._jobs: dict[str, Job] = {}
        self._running: Job | None = None
        self._thread: threading.Thread | None = None

    # --- what clients see ------------------------------------------------------------------------------------

    def submit(self, work, keep: bool = True) -> tuple[Job, dict]:
        """Queue ``work`` (a ``work.Work``); -> (the job, its state as the client first sees it). ``keep``: a
        job of the job API (kept after it finishes); False for the synchronous endpoints' own jobs."""
        job = Job(work.kind, work, keep)
        with self._cond:
            self._prune()
            if len(self._queue) >= MAX_QUEUED:
                raise QueueFull(f"jobs: {MAX_QUEUED} jobs are waiting for the model already; try again later")
            self._queue.append(job)
            if keep:
                self._jobs[job.id] = job
            state = self._state(job)
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._work, name="kinetween-jobs", daemon=True)
                self._thread.start()
            self._cond.notify_all()
        return job, state

    def get(self, job_id) -> Job:
        with self._cond:
            self._prune()
            job = self._jobs.get(str(job_id))
        if job is None:
            raise JobNotFound(f"job: no job with id {str(job_id)[:80]!r} on this server (finished jobs are kept "
                              f"{KEEP_S // 60} minutes)")
        return job

    def state(self, job_id) -> dict:
        job = self.get(job_id)
        with self._cond:
            return self._state(job)

    def result(self, job_id) -> dict:
        job = self.get(job_id)
        if job.status != "done" or job.result is None:
            detail = f": {job.error}" if job.error else f" ({job.done} of {job.total} steps done)"
            raise JobNotDone(f"job {job.id}: {job.status}{detail}; the result is there once the status is done")
        return job.result

    def cancel(self, job: Job) -> dict:
        """Cancel a queued or running job (a running one stops at its next denoising step); forget a finished
        one. -> its state."""
        with self._cond:
            job.cancelled.set()
            if job in self._queue:
                self._queue.remove(job)
                self._finish(job, "cancelled")
            elif job.status in FINISHED:
                self._jobs.pop(job.id, None)
            return self._state(job)

    def summary(self) -> dict:
        with self._cond:
            return {"running": self._running is not None, "queued": len(self._queue)}

    # --- the worker ------------------------------------------------------------------------------------------

    def _state(self, job: Job) -> dict:
        if job.status == "queued":
            position = self._queue.index(job) + (self._running is not None) if job in self._queue else 0
        else:
            position = 0
        return {"id": job.id, "kind": job.kind, "status": job.status, "position": position, "done": job.done,
                "total": job.total, "error": job.error}

    def _work(self):
        while True:
            with self._cond:
                while not self._queue:
                    self._cond.wait()
                job = self._queue.popleft()
                self._running, job.status = job, "running"
            status, result = "failed", None
            try:
                job.progress(0, job.total)
                result = job.work.run(job.progress)
                status = "done"
            except Cancelled:
                status = "cancelled"
            except KinetweenError as err:
                job.error, job.exception = " ".join(str(err).split()), err
            except MemoryError as err:
                job.error, job.exception = "the server ran out of memory for this request", err
            except Exception as err:  # noqa: BLE001 - a bug: reported on the job, the worker carries on
                job.error, job.exception = f"internal error: {type(err).__name__}: {err}", err
                traceback.print_exc()
            with self._cond:
                self._running = None
                if status == "done":
                    job.result, job.done = result, job.total
                self._finish(job, status)
                self._cond.notify_all()

    def _finish(self, job: Job, status: str) -> None:
        job.status, job.finished_at = status, time.monotonic()
        if not job.keep:
            job.work = None
        job.finished.set()
        self._prune()

    def _prune(self) -> None:
        """Drop finished jobs past KEEP_S, past KEEP_JOBS, and the oldest results past KEEP_JOINT_FRAMES."""
        now = time.monotonic()
        finished = sorted((j for j in self._jobs.values() if j.status in FINISHED), key=lambda j: j.finished_at)
        for j in finished:
            if now - j.finished_at > KEEP_S:
                self._jobs.pop(j.id, None)
        finished = [j for j in finished if j.id in self._jobs]
        for j in finished[:max(0, len(finished) - KEEP_JOBS)]:
            self._jobs.pop(j.id, None)
        kept = [j for j in finished if j.id in self._jobs and j.result is not None]
        held = sum(j.work.size for j in kept)
        for j in kept:
            if held <= KEEP_JOINT_FRAMES:
                break
            held -= j.work.size
            self._jobs.pop(j.id, None)


# --- HTTP --------------------------------------------------------------------------------------------------

def streamed(doc, size: int = 0):
    """A response document (``work.iter_json``; or a function making it) as a streamed JSON response; one of
    more than ``limits.HEAVY_JOINT_FRAMES`` is made and written while no other large one is."""
    from fastapi.responses import StreamingResponse

    from kinetween.server.limits import HEAVY, HEAVY_JOINT_FRAMES
    from kinetween.server.work import iter_json

    def pieces():
        if size <= HEAVY_JOINT_FRAMES:
            yield from iter_json(doc() if callable(doc) else doc)
            return
        with HEAVY:
            yield from iter_json(doc() if callable(doc) else doc)

    return StreamingResponse(pieces(), media_type="application/json")


async def wait_for(request, queue: JobQueue, work):
    """Run ``work`` as a job of its own and answer with its result; when the client goes away first, cancel it
    (the worker stops at the next denoising step)."""
    import asyncio

    from fastapi.responses import Response

    job, _ = queue.submit(work, keep=False)
    try:
        while not job.finished.is_set():
            if await request.is_disconnected():
                queue.cancel(job)
                return Response(status_code=499)
            await asyncio.sleep(0.05)
    except BaseException:  # the handler itself cancelled (server shutting down)
        queue.cancel(job)
        raise
    if job.status == "done":
        return streamed(job.result, work.size)
    if job.exception is not None:
        raise job.exception
    raise KinetweenError(f"{work.kind}: {job.error or job.status}")


def add_routes(app, server, errors: dict) -> None:
    """The job API (module docstring) on ``app``; ``server.jobs`` is the queue, ``errors`` the documented
    error answers."""
    from fastapi.concurrency import run_in_threadpool
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse
    from pydantic import ValidationError

    from kinetween.server.work import inbetween_work, stitch_work

    kinds = {"inbetween": (S.InbetweenRequest, inbetween_work), "stitch": (S.StitchRequest, stitch_work)}

    @app.post("/api/jobs", status_code=202, response_model=S.JobQueued, responses=errors)
    async def submit_job(body: S.JobRequest):
        """Queue an in-between or a stitch (``request``: the body of POST /api/inbetween or /api/stitch),
        checked here; poll GET /api/jobs/{id}, then GET /api/jobs/{id}/result."""
        schema, prepare = kinds[body.kind]
        try:
            req = schema.model_validate(body.request)
        except ValidationError as err:
            raise RequestValidationError([{**e, "loc": ("body", *e.get("loc", ()))} for e in err.errors()]) from None
        work = await run_in_threadpool(prepare, server, req)
        job, state = server.jobs.submit(work)
        return JSONResponse({"id": state["id"], "status": state["status"], "position": state["position"]},
                            status_code=202)

    @app.get("/api/jobs/{job_id}", response_model=S.JobState, responses=errors)
    def job_state(job_id: str):
        return server.jobs.state(job_id)

    @app.get("/api/jobs/{job_id}/result", responses={**errors, "409": {"model": S.Error,
                                                                      "description": "the job is not done"}})
    def job_result(job_id: str):
        """Exactly what POST /api/inbetween or /api/stitch answers, once the job is done."""
        return streamed(server.jobs.result(job_id), server.jobs.get(job_id).work.size)

    @app.delete("/api/jobs/{job_id}", response_model=S.JobState, responses=errors)
    def cancel_job(job_id: str, request: Request):
        """Cancel a queued or running job (it stops at its next denoising step); a finished job is forgotten."""
        return server.jobs.cancel(server.jobs.get(job_id))
