"""The one reader of kinetween's versioned JSON files (a dataset's meta.json, a checkpoint's and an evaluator's
config.json): size-limited, UTF-8, nesting checked before parsing, a JSON object of the expected format and
version, or a typed error naming the file and what is wrong with it.
"""

from __future__ import annotations

import json
from pathlib import Path

from kinetween.errors import KinetweenError, quote
from kinetween.fileio import MAX_JSON_BYTES, json_depth_ok, read_bytes_limited


def read_json_file(path, error: type[KinetweenError], what: str = "JSON file", missing: str = "") -> object:
    """The parsed JSON of ``path`` (at most MAX_JSON_BYTES), or ``error`` naming the file: missing (followed by
    ``missing``, a hint), unreadable, too large, not UTF-8, nested too deeply or not JSON."""
    f = Path(path)
    try:
        text = read_bytes_limited(f, MAX_JSON_BYTES, what).decode("utf-8")
    except FileNotFoundError:
        raise error(f"{f}: missing{missing}") from None
    except OSError as err:
        raise error(f"{f}: cannot read file: {err.strerror or err}") from None
    except UnicodeDecodeError as err:
        raise error(f"{f}: corrupt (not UTF-8 text at byte {err.start})") from None
    except KinetweenError as err:  # too large
        raise error(str(err)) from None
    if not json_depth_ok(text):
        raise error(f"{f}: corrupt JSON (nested too deeply)")
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as err:
        raise error(f"{f}: corrupt JSON ({str(err)[:200]})") from None


def check_format(meta, path, error: type[KinetweenError], *, version: int, name: str | None = None,
                 what: str = "", again: str = "") -> dict:
    """``meta`` (read from ``path``) as a dict: a JSON object whose "format" is ``name`` (when given; else it is
    not a kinetween ``what``) and whose "format_version" is ``version`` (else ``again`` says how to make a new
    one)."""
    if not isinstance(meta, dict):
        raise error(f"{path}: expected a JSON object, got {type(meta).__name__}")
    if name is not None and meta.get("format") != name:
        raise error(f"{path}: not a kinetween {what}")
    found = meta.get("format_version")
    if found != version:
        shown = repr(found) if isinstance(found, (int, float, type(None))) else quote(found)
        raise error(f"{path}: format_version {shown}, this kinetween reads {version}{again}")
    return meta


def read_versioned_json(path, error: type[KinetweenError], *, version: int, name: str | None = None,
                        what: str = "", missing: str = "", again: str = "") -> dict:
    """``read_json_file`` then ``check_format``."""
    return check_format(read_json_file(path, error, f"{what} JSON file".strip(), missing), path, error,
                        version=version, name=name, what=what, again=again)
