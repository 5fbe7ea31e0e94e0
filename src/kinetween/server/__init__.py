"""``kinetween serve``: a local HTTP server that loads the model once, answers JSON requests (in-between, stitch,
clips, convert; OpenAPI schema at /openapi.json, docs at /docs) and serves the browser editor at /.

The application is in ``app.py`` (why FastAPI: its docstring), the request and response shapes in
``schemas.py``, the clips in ``clips.py``, the editor in ``static/`` (plain ES modules and three.js, vendored
with its licence in ``static/vendor/three/``; no build step).
"""

from __future__ import annotations

import dataclasses
import ipaddress
import socket
import sys
import threading
import time
import warnings

from kinetween.errors import KinetweenError

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def listen(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> socket.socket:
    """A listening TCP socket on ``host``:``port`` (0: a free port), or KinetweenError naming the address."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as err:
        raise KinetweenError(f"--host: cannot resolve {host!r} ({err.strerror})") from None
    family, kind, proto, _, addr = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(addr)
        sock.listen(128)
    except OSError as err:
        sock.close()
        raise KinetweenError(f"--port: cannot listen on {host}:{port} ({err.strerror or err})") from None
    return sock


def url_of(sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    return f"http://{f'[{host}]' if ':' in host else host}:{port}/"


def _few_malloc_arenas() -> None:
    """glibc gives each thread of the pool a malloc arena of its own, which keeps memory a large request freed
    from going back to the others; two arenas keep the process's size near what it uses (no-op elsewhere)."""
    import ctypes
    import ctypes.util

    try:
        ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt(-8, 2)  # M_ARENA_MAX
    except (OSError, AttributeError):
        pass


def serve(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, checkpoint=None, device: str = "cpu",
          open_browser: bool = False, upload_bytes: int | None = None, allow_hosts=(), client_timeout_s=None,
          print_fn=print) -> int:
    """Load the model, listen on ``host``:``port`` and serve until interrupted (Ctrl-C); returns 0.
    ``print_fn`` gets the address line once the server answers. The server answers the Host names of localhost,
    ``host`` and ``allow_hosts`` only; bound beyond localhost, it needs a token, printed in its URL.
    ``client_timeout_s``: seconds a client has for a request's head and before its body's minimum rate applies
    (default: ``limits.TIMEOUTS``')."""
    import uvicorn

    from kinetween.api import load_model
    from kinetween.server import limits
    from kinetween.server.app import MAX_UPLOAD_BYTES, create_app

    _few_malloc_arenas()
    sock = listen(host, port)  # first, so that a busy port is reported before the model loads
    try:
        token = None
        if not is_loopback(host):
            token = limits.new_token()
            warnings.warn(f"--host {host}: the server is reachable from other machines; requests need the token in "
                          "the URL printed below")
        for name in allow_hosts:
            if not name or any(c in name for c in "/ ?#@"):
                raise KinetweenError(f"--allow-host: {name!r} is not a host name")
        timeouts = limits.TIMEOUTS
        if client_timeout_s is not None:
            if not 0 < client_timeout_s <= 3600:
                raise KinetweenError(f"--client-timeout: {client_timeout_s:g} is not in (0, 3600] seconds")
            timeouts = dataclasses.replace(timeouts, header_s=client_timeout_s, body_grace_s=client_timeout_s)
        model = load_model(checkpoint, device=device)
        app = create_app(model, checkpoint=checkpoint, upload_bytes=upload_bytes or MAX_UPLOAD_BYTES,
                         hosts=limits.allowed_hosts(host, allow_hosts), token=token, timeouts=timeouts)
        server = uvicorn.Server(limits.uvicorn_config(app, timeouts))
        url = url_of(sock)
        page = url + (f"?token={token}" if token else "")

        def announce():
            while not server.started and not server.should_exit:
                time.sleep(0.02)
            if server.started:
                print_fn(f"kinetween serve: {url} (model {app.state.server.checkpoint_label}, {model.fps:g} fps, "
                         f"window {model.window}); the editor is at {page}, the API at {url}docs; Ctrl-C stops")
                if open_browser:
                    import webbrowser

                    if not webbrowser.open(page):
                        print(f"kinetween serve: could not open a browser; open {url}", file=sys.stderr)

        threading.Thread(target=announce, daemon=True).start()
        try:
            server.run(sockets=[sock])
        except KeyboardInterrupt:  # uvicorn shuts down cleanly on Ctrl-C, then passes the signal on
            pass
        print_fn("kinetween serve: stopped")
    finally:
        sock.close()
    return 0
