"""Progress and cancellation of sampling: a small hook that every sampling path takes.

``inbetween(..., progress=fn)`` and ``stitch(..., progress=fn)`` call ``fn(done, total)`` once before any work
(``done`` = 0) and after every denoising step of every window (a baseline method: after every window), ``total``
being known from the start (``inbetween_steps``, ``stitch_steps``). ``fn`` may raise ``Cancelled`` (or any error)
to stop the work between two steps: the exception goes up through the library call and nothing is returned.
The server's job queue (``server/jobs.py``) and its synchronous endpoints (to stop when the client has gone) use
it; a command-line progress bar could too.
"""

from __future__ import annotations

import math
from typing import Callable

from kinetween.errors import KinetweenError

ProgressFn = Callable[[int, int], None]


class Cancelled(KinetweenError):
    """Raised by a progress callback to stop sampling between two denoising steps."""


class Counter:
    """Counts units of work (denoising steps of a window) towards ``total`` and reports each to ``progress``.
    One Counter can be shared by several calls (``stitch`` passes its own to each transition's ``inbetween``)."""

    def __init__(self, progress: ProgressFn, total: int):
        self.progress, self.total, self.done = progress, int(total), 0

    def start(self) -> None:
        self.progress(self.done, self.total)

    def step(self, n: int = 1) -> None:
        self.done = min(self.done + n, self.total)
        self.progress(self.done, self.total)


def counter_for(progress, total: int) -> Counter | None:
    """``progress`` as a Counter: None stays None, a Counter is used as it is (its total already counts this
    call's work), a callable gets a new Counter of ``total`` that reports 0 at once."""
    if progress is None:
        return None
    if isinstance(progress, Counter):
        return progress
    if not callable(progress):
        raise KinetweenError(f"progress: expected a function progress(done, total), got {type(progress).__name__}")
    counter = Counter(progress, total)
    counter.start()
    return counter


def window_count(length: int, window: int, overlap: int) -> int:
    """The windows an output of ``length`` frames is generated in (as ``inbetween._window_starts`` makes them)."""
    if length <= window:
        return 1
    step = max(1, window - overlap)
    return len(range(0, length - window, step)) + 1


def model_steps(model, config) -> int:
    """Denoising steps of one window under ``config`` (a SampleConfig)."""
    return int(config.num_inference_steps or model.schedule.num_steps)


def inbetween_steps(model, length: int, num_samples: int, config, method: str = "model", chunk: int = 64) -> int:
    """The ``total`` that ``inbetween`` reports: windows x batches of ``chunk`` samples x denoising steps (a
    baseline method: one unit per window)."""
    windows = window_count(length, model.window, config.overlap)
    if method != "model":
        return windows
    return windows * math.ceil(num_samples / chunk) * model_steps(model, config)
