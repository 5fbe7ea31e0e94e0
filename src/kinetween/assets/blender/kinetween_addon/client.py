"""HTTP to ``kinetween serve`` with the standard library only (Blender's Python has no torch, and no requests),
and starting a server when none answers.

Every failure is a ``ServerError`` with a one-line message that names the address, the endpoint or the command.
"""

import atexit
import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request

# Local addresses are never sent through an HTTP proxy from the environment.
_OPENER = urllib.request.build_opener(urllib.request.ProxyHandler({}))
_STARTED = []  # (Popen, log path) of the servers this add-on started; stopped on unregister and at exit


class ServerError(Exception):
    """A one-line message for the operator's report."""


class Unreachable(ServerError):
    """Nothing answers at the address."""


def _one_line(text) -> str:
    return " ".join(str(text).split())


def split_token(address: str):
    """"http://host:8765/?token=abc" -> ("http://host:8765", "abc"); no token: (the address, None)."""
    parts = urllib.parse.urlsplit(address.strip())
    token = urllib.parse.parse_qs(parts.query).get("token", [None])[0]
    base = urllib.parse.urlunsplit((parts.scheme, parts.netloc, parts.path, "", "")) if parts.query else address
    return base.rstrip("/"), token


def request(address: str, method: str, path: str, body=None, timeout: float = 300.0) -> dict:
    """``method path`` on the server at ``address`` with a JSON body; the decoded JSON answer. An address with
    ``?token=...`` (the URL a server bound beyond localhost prints) sends that token with every request."""
    base, token = split_token(address)
    url = base + path
    data = json.dumps(body).encode("utf-8") if body is not None else None
    headers = {"Content-Type": "application/json"}
    if token:
        headers["X-Kinetween-Token"] = token
    req = urllib.request.Request(url, data=data, method=method, headers=headers)
    try:
        with _OPENER.open(req, timeout=timeout) as r:
            return json.loads(r.read().decode("utf-8"))
    except urllib.error.HTTPError as e:
        try:
            message = json.loads(e.read().decode("utf-8"))["error"]
        except Exception:  # not kinetween's {"error": ...}: another program on that port
            message = f"HTTP {e.code} {e.reason} (is this a kinetween server?)"
        raise ServerError(f"{path}: {_one_line(message)}") from None
    except (urllib.error.URLError, OSError) as e:
        reason = getattr(e, "reason", e)
        raise Unreachable(f"no kinetween server at {address} ({_one_line(reason)})") from None
    except ValueError:
        raise ServerError(f"{method} {url}: the answer is not JSON (is this a kinetween server?)") from None


def health(address: str, timeout: float = 2.0) -> dict:
    out = request(address, "GET", "/api/health", timeout=timeout)
    if out.get("status") != "ok":
        raise ServerError(f"{address}/api/health: answered {out!r}, not a kinetween server")
    return out


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _port_free(host: str, port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def find_command(command: str):
    """The path of the kinetween command: a name on PATH or a path to an executable; None if neither."""
    found = shutil.which(command)
    if found:
        return found
    path = os.path.expanduser(command)
    return path if os.path.isfile(path) and os.access(path, os.X_OK) else None


def start_server(address: str, command: str, wait_s: float = 120.0) -> str:
    """Start ``command serve`` on this machine and wait for its /api/health; returns its address (the given port
    if it is free, otherwise one the system picks)."""
    exe = find_command(command)
    if exe is None:
        raise Unreachable(f"no kinetween server at {address}, and the command {command!r} to start one was not "
                          "found (set its path in the add-on's preferences, or run `kinetween serve`)")
    parts = urllib.parse.urlsplit(address if "//" in address else "http://" + address)
    host = parts.hostname or "127.0.0.1"
    if host not in ("127.0.0.1", "localhost", "::1"):
        raise Unreachable(f"no kinetween server at {address}; the add-on starts one only on this machine "
                          "(127.0.0.1)")
    host = "127.0.0.1"
    port = parts.port if parts.port and _port_free(host, parts.port) else _free_port(host)
    log = tempfile.NamedTemporaryFile("w+", prefix="kinetween-serve-", suffix=".log", delete=False)
    proc = subprocess.Popen([exe, "serve", "--host", host, "--port", str(port)], stdin=subprocess.DEVNULL,
                            stdout=log, stderr=subprocess.STDOUT)
    _STARTED.append((proc, log.name))
    new = f"http://{host}:{port}"
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log.seek(0)
            lines = [line for line in log.read().splitlines() if line.strip()]
            raise ServerError(f"{exe} serve --port {port} stopped (exit code {proc.returncode}): "
                              f"{_one_line(lines[-1]) if lines else 'no output'}")
        try:
            health(new, timeout=1.0)
            return new
        except Unreachable:
            time.sleep(0.2)
    stop_servers()
    raise ServerError(f"{exe} serve --port {port} did not answer /api/health within {wait_s:g} s")


def connect(address: str, command: str, auto_start: bool) -> str:
    """The address of a running server: ``address`` if it answers, else a server started with ``command``
    (when ``auto_start``)."""
    try:
        health(address)
        return address
    except Unreachable as e:
        if not auto_start:
            raise Unreachable(f"{e}; start one with `kinetween serve`, or tick Start server in the add-on's "
                              "preferences") from None
    return start_server(address, command)


def stop_servers() -> None:
    """Stop the servers this add-on started (by their process, never by name)."""
    while _STARTED:
        proc, log = _STARTED.pop()
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        try:
            os.unlink(log)
        except OSError:
            pass


def started_pids() -> list:
    return [proc.pid for proc, _ in _STARTED if proc.poll() is None]


atexit.register(stop_servers)
