"""Operator stops: Ctrl-C (SIGINT), SIGTERM (a service manager, ``kill``) and SIGHUP (the
terminal closed) all end a bench command the same way — hold, slow return home, an event,
the session left readable — instead of SIGTERM/SIGHUP killing the process mid-motion.

:func:`operator_stop_signals` turns each of them into :class:`OperatorStop`, a
``KeyboardInterrupt``, so every ``except KeyboardInterrupt`` path (and the "second Ctrl-C stops
at once" rule) covers all three.
"""

from __future__ import annotations

import contextlib
import functools
import signal
import threading
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any, TypeVar

T = TypeVar("T")

STOP_SIGNALS = tuple(s for s in (signal.SIGINT, getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
                     if s is not None)


class OperatorStop(KeyboardInterrupt):
    """The operator (or the system) asked the command to stop: ``signum`` says how."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        self.name = signal.Signals(signum).name
        super().__init__(self.name)

    @property
    def exit_code(self) -> int:
        """The shell's convention for a process ended by this signal (128 + signum)."""
        return 128 + self.signum


def stop_name(e: BaseException) -> str:
    """"SIGTERM" for an :class:`OperatorStop`, "SIGINT" for a plain KeyboardInterrupt."""
    return e.name if isinstance(e, OperatorStop) else "SIGINT"


@contextlib.contextmanager
def operator_stop_signals() -> Iterator[None]:
    """While inside, SIGINT/SIGTERM/SIGHUP raise :class:`OperatorStop` in the main thread.

    Outside the main thread (where Python cannot install handlers) it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        raise OperatorStop(signum)

    old = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    for s in STOP_SIGNALS:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def stops_on_signals(func: Callable[..., T]) -> Callable[..., T]:
    """Decorator: run ``func`` inside :func:`operator_stop_signals` (for CLI commands that move the robot)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> T:
        with operator_stop_signals():
            return func(*args, **kwargs)

    return wrapper
