"""Waiting for a condition with a deadline: the suite's one way to synchronise with a process.

A test never sleeps for a guessed time; it polls a condition and fails, naming what it waited
for, when the deadline passes. The deadline is a timeout, not a timing check: on a loaded
machine a test may wait longer, never conclude differently.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

_NEVER = threading.Event()  # never set: its wait() is the polling interval


def wait_for(cond: Callable[[], object], timeout_s: float = 10.0, what: str = "condition", *,
             poll: Callable[[], None] | None = None, poll_s: float = 0.02) -> object:
    """Poll ``cond`` until it returns something truthy and return that.

    Between checks ``poll()`` is called when given (e.g. to pump a bus), otherwise the thread
    waits ``poll_s``. Raises AssertionError after ``timeout_s`` [s], naming ``what``.
    """
    deadline = time.monotonic() + timeout_s
    while not (value := cond()):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        if poll is not None:
            poll()
        else:
            _NEVER.wait(poll_s)
    return value
