"""SIGINT and SIGTERM: what they ask of a command, from the process's start to its end.

From the moment ``hil`` starts, before it imports anything else, both end the process with one
line and exit status 128 + signal (130, 143), no traceback: at first at once
(:func:`exit_on_signals`: the command line is still loading), then, once the command line runs,
by raising :class:`Interrupted` (:func:`raise_on_signals`), which it turns into that line after
the command's own clean-up.

A command that runs something the signals should end takes them over with
:func:`stop_on_signals`: every signal sets ``stop``; with a ``request`` event, the first one
sets ``request`` instead (a drive's controlled stop) and a second one sets ``stop`` (at once).
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

HANDLED = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    """A signal asked the process to end (a BaseException, like KeyboardInterrupt: no
    ``except Exception`` may swallow it)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_status(self) -> int:
        return exit_status(self.signum)


def exit_status(signum: int) -> int:
    """The shell's status for a process ended by ``signum`` (130 for SIGINT, 143 for SIGTERM)."""
    return 128 + signum


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name


def _raise(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signum)


def exit_on_signals(name: str) -> None:
    """SIGINT and SIGTERM print ``NAME: interrupted (SIG...)`` and exit 128 + signal from now on
    (SystemExit, which Python ends on without a traceback wherever it is raised, even in the
    middle of an import)."""
    def leave(signum: int, frame: FrameType | None) -> None:
        sys.stderr.write(f"{name}: interrupted ({signal_name(signum)})\n")
        raise SystemExit(exit_status(signum))

    if threading.current_thread() is threading.main_thread():
        for sig in HANDLED:
            signal.signal(sig, leave)


def raise_on_signals() -> None:
    """SIGINT and SIGTERM raise :class:`Interrupted` in the main thread from now on."""
    if threading.current_thread() is threading.main_thread():
        for sig in HANDLED:
            signal.signal(sig, _raise)


class Signals:
    """What the signals have asked for so far, under :func:`stop_on_signals`."""

    def __init__(self, stop: threading.Event, request: threading.Event | None) -> None:
        self.stop = stop
        self.request = request
        self.first: int | None = None  # the first signal's number
        self.count = 0

    @property
    def exit_status(self) -> int | None:
        return exit_status(self.first) if self.first is not None else None

    def describe(self) -> str:
        """Who asked for the stop: the first signal's name, else a caller's request."""
        return signal_name(self.first) if self.first is not None else "a stop request"

    def handle(self, signum: int, frame: FrameType | None = None) -> None:
        self.count += 1
        if self.first is None:
            self.first = signum
        if self.request is not None and not self.request.is_set():
            self.request.set()
        else:
            self.stop.set()


@contextmanager
def stop_on_signals(
    stop: threading.Event,
    request: threading.Event | None = None,
    warnings: list[str] | None = None,
) -> Iterator[Signals]:
    """SIGINT/SIGTERM set ``request`` (the first, when given) or ``stop`` until the block ends;
    then the previous handlers return. Signals go to the main thread only: elsewhere nothing is
    installed (the caller's events are all) and ``warnings`` says so."""
    signals = Signals(stop, request)
    if threading.current_thread() is not threading.main_thread():
        if warnings is not None:
            warnings.append(
                "signal handling needs the main thread; SIGINT/SIGTERM not handled by the loop"
            )
        yield signals
        return
    previous = {sig: signal.signal(sig, signals.handle) for sig in HANDLED}
    try:
        yield signals
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
