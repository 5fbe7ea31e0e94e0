"""What one request may cost ``kinetween serve``, and who may ask: checked before any work.

- **The response budget**: frames x joints x motions of what a request returns, counted after resampling to the
  asked fps (``MAX_RESPONSE_JOINT_FRAMES``; positions and BVH text are both about 60 bytes a joint-frame of
  JSON). Responses are encoded a block of frames at a time (``work.iter_json``), so the memory a response
  takes is about that of its motions, not of its text: the heaviest accepted request keeps the server process
  under 1 GB (tests/test_server_limits.py measures it).
- **The work budget**: windows x denoising steps x samples of one request (``MAX_WORK``; a 10,000-frame
  in-between with 5 samples at the default 5 steps is 4,175), and the clips of one stitch (``MAX_STITCH_CLIPS``).
- **The Host header**: only the localhost names and the bound address are answered (a web page on another site
  cannot reach the server by rebinding its DNS name to 127.0.0.1); ``--allow-host NAME`` adds names.
- **A token** when the server is bound beyond localhost: printed in the page's URL at start; the page keeps it in
  a cookie, the Blender add-on sends it as ``X-Kinetween-Token``.
- **Connection timeouts** (``Timeouts``; ``kinetween serve --client-timeout`` sets the first two): request
  headers must arrive within ``header_s`` of the connection's start (or of the last response), a body at no less
  than ``min_body_rate`` bytes a second after ``body_grace_s``, and an idle kept-alive connection is closed after
  ``keep_alive_s``.
- **Memory held**: the uploaded clips together at most ``MAX_HELD_JOINT_FRAMES``; large responses and uploads are
  made one at a time (``HEAVY``).
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import secrets
import socket
import threading
from dataclasses import dataclass

from kinetween.errors import KinetweenError

MAX_RESPONSE_JOINT_FRAMES = 1_000_000  # frames x joints x motions of one response (about 80 MB of JSON)
MAX_HELD_JOINT_FRAMES = 3_000_000  # of the uploaded clips a server holds, together (about 170 MB)
MAX_WORK = 5_000  # windows x denoising steps x samples of one request
MAX_STITCH_CLIPS = 100
MAX_CONNECTIONS = 200  # open connections and tasks; more are answered 503 at once
HEAVY = threading.Lock()  # one large response or upload made at a time, so that clients at once do not add up
HEAVY_JOINT_FRAMES = 200_000  # a response over this takes HEAVY
HEAVY_UPLOAD_CHARS = 1 << 20  # an upload over this is parsed under HEAVY
LOCAL_HOSTS = ("localhost", "127.0.0.1", "::1")
TEST_HOST = "testserver"  # Starlette's TestClient's Host; no public DNS name can take it
TOKEN_HEADER = "x-kinetween-token"
TOKEN_COOKIE = "kinetween_token"


@dataclass(frozen=True)
class Timeouts:
    """How long the server waits for a client, in seconds: a whole request head within ``header_s`` of the
    connection's start (or of its last response); a body at ``min_body_rate`` bytes a second on average after
    ``body_grace_s``; an idle kept-alive connection is closed after ``keep_alive_s``."""

    header_s: float = 10.0
    body_grace_s: float = 10.0
    min_body_rate: int = 64 * 1024
    keep_alive_s: float = 5.0

    def body_deadline(self, received: int) -> float:
        """Seconds a body of ``received`` bytes so far may have taken."""
        return self.body_grace_s + received / self.min_body_rate


TIMEOUTS = Timeouts()


class OverBudget(KinetweenError):
    """A request that would cost more than the server gives one request; ``http_status`` is its answer."""

    http_status = 413


class TooMuchWork(OverBudget):
    http_status = 422


def check_response(frames: int, joints: int, motions: int = 1, what: str = "request") -> None:
    """OverBudget (413) when ``motions`` motions of ``frames`` frames x ``joints`` joints is over the budget."""
    size = int(frames) * int(joints) * int(motions)
    if size > MAX_RESPONSE_JOINT_FRAMES:
        shown = f"{motions} x " if motions != 1 else ""
        raise OverBudget(f"{what}: the response would be {shown}{frames:,} frames x {joints} joints = {size:,} joint "
                         f"frames, more than the {MAX_RESPONSE_JOINT_FRAMES:,} this server returns for one request "
                         "(ask for fewer frames, samples or a lower fps)")


def check_work(work: int, what: str = "request", detail: str = "") -> None:
    """TooMuchWork (422) when ``work`` (windows x denoising steps x samples) is over ``MAX_WORK``."""
    if work > MAX_WORK:
        raise TooMuchWork(f"{what}: {detail + ' = ' if detail else ''}{work:,} window steps, more than the "
                          f"{MAX_WORK:,} this server does for one request (fewer frames, samples or "
                          "num_inference_steps)")


def check_stitch_clips(n: int) -> None:
    if n > MAX_STITCH_CLIPS:
        raise TooMuchWork(f"clips: {n} clips, more than the {MAX_STITCH_CLIPS} this server stitches in one request")


def resampled_frames(frames: int, fps: float, to_fps: float | None) -> int:
    """Frames of a ``frames``-frame motion at ``fps`` resampled to ``to_fps`` (as ``Motion.resample`` makes them)."""
    if to_fps is None or abs(to_fps - fps) < 1e-9:
        return int(frames)
    ratio = fps / to_fps
    if abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1:
        return -(-int(frames) // int(round(ratio)))
    return int(min((frames - 1) / ratio + 1e-9, 1e18)) + 1


# --- who may ask -------------------------------------------------------------------------------------------

def allowed_hosts(bound: str, extra=()) -> tuple[str, ...]:
    """The Host names a server bound to ``bound`` answers: localhost names, the bound address, ``extra``; a
    wildcard address (0.0.0.0, ::) adds this machine's name and addresses."""
    names = [*LOCAL_HOSTS, bound]
    try:
        if ipaddress.ip_address(bound).is_unspecified:
            host = socket.gethostname()
            names += [host, socket.getfqdn()]
            names += socket.gethostbyname_ex(host)[2]
    except (ValueError, OSError):
        pass
    names += list(extra)
    return tuple(dict.fromkeys(n.strip().lower().strip("[]") for n in names if n and n.strip()))


def host_name(value: str) -> str:
    """The name part of a Host header: "[::1]:8765" -> "::1", "Localhost:80" -> "localhost"."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1:].partition("]")[0]
    if value.count(":") == 1:
        return value.partition(":")[0]
    return value


def new_token() -> str:
    return secrets.token_urlsafe(18)


async def _refuse(send, status: int, message: str, headers=()):
    body = json.dumps({"error": message}).encode("utf-8")
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *headers]})
    await send({"type": "http.response.body", "body": body})


class Guard:
    """ASGI middleware: a Host outside ``hosts`` gets 403 (DNS rebinding); with a ``token``, a request without it
    (header, cookie or ``?token=``) gets 401. A page opened with the right ``?token=`` gets it as a cookie, so
    the editor's own requests carry it."""

    def __init__(self, app, hosts=(*LOCAL_HOSTS, TEST_HOST), token: str | None = None):
        self.app, self.hosts, self.token = app, frozenset(h.lower() for h in hosts), token

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        host = host_name(headers.get(b"host", b"").decode("latin-1"))
        if host not in self.hosts:
            return await _refuse(send, 403, f"Host {host!r}: this server answers only {', '.join(sorted(self.hosts))} "
                                 "(a page on another site may not reach it; kinetween serve --allow-host NAME adds a "
                                 "name)")
        if self.token is None:
            return await self.app(scope, receive, send)
        given = headers.get(TOKEN_HEADER.encode(), b"").decode("latin-1")
        auth = headers.get(b"authorization", b"").decode("latin-1")
        if not given and auth.lower().startswith("bearer "):
            given = auth[7:].strip()
        if not given:
            cookie = headers.get(b"cookie", b"").decode("latin-1")
            given = next((c.partition("=")[2] for c in cookie.replace(" ", "").split(";")
                          if c.startswith(TOKEN_COOKIE + "=")), "")
        from_query = False
        if not given:
            from urllib.parse import parse_qs

            given = (parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token") or [""])[0]
            from_query = bool(given)
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            return await _refuse(send, 401, f"{scope.get('path', '/')}: this server needs its token (open the URL "
                                 "kinetween serve printed, with ?token=..., or send the X-Kinetween-Token header)")
        if not from_query:
            return await self.app(scope, receive, send)

        async def send_with_cookie(message):
            if message["type"] == "http.response.start":
                cookie = f"{TOKEN_COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict".encode()
                message = {**message, "headers": [*message.get("headers", []), (b"set-cookie", cookie)]}
            await send(message)

        await self.app(scope, receive, send_with_cookie)


# --- connection timeouts -----------------------------------------------------------------------------------

async def receive_body(receive, started: float, received: int, timeouts: Timeouts = TIMEOUTS):
    """The next body message of ``receive`` for a body started at ``started`` (the loop's clock) of which
    ``received`` bytes have come; TimeoutError when it comes too slowly (``Timeouts.body_deadline``)."""
    loop = asyncio.get_running_loop()
    wait = started + timeouts.body_deadline(received) - loop.time()
    return await asyncio.wait_for(receive(), timeout=max(0.01, wait))


def protocol_class(header_s: float = TIMEOUTS.header_s):
    """uvicorn's h11 protocol with a deadline on request headers: a connection that has not sent a whole request
    head within ``header_s`` of its start (or of its last response) is closed."""
    from uvicorn.protocols.http.h11_impl import H11Protocol

    class TimedH11Protocol(H11Protocol):
        _head_timer = None

        def _arm(self):
            self._disarm()
            self._head_timer = self.loop.call_later(header_s, self._head_expired)

        def _disarm(self):
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None

        def _head_expired(self):
            self._head_timer = None
            if (self.cycle is None or self.cycle.response_complete) and not self.transport.is_closing():
                self.transport.close()

        def connection_made(self, transport):
            super().connection_made(transport)
            self._arm()

        def connection_lost(self, exc):
            self._disarm()
            super().connection_lost(exc)

        def handle_events(self):
            cycle = self.cycle
            super().handle_events()
            if self.cycle is not cycle and self.cycle is not None:  # a whole request head arrived
                self._disarm()

        def on_response_complete(self):
            super().on_response_complete()
            if not self.transport.is_closing() and (self.cycle is None or self.cycle.response_complete):
                self._arm()

    return TimedH11Protocol


def uvicorn_config(app, timeouts: Timeouts = TIMEOUTS, **kwargs):
    """uvicorn.Config for ``app`` with ``timeouts`` (the body's are ``app``'s own: ``create_app``) and this
    module's connection limit set explicitly."""
    import uvicorn

    options = dict(http=protocol_class(timeouts.header_s), timeout_keep_alive=timeouts.keep_alive_s, limit_concurrency=MAX_CONNECTIONS,
                   log_level="warning", access_log=False, timeout_graceful_shutdown=2, ws="none")
    options.update(kwargs)
    return uvicorn.Config(app, **options)
