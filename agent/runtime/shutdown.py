"""Turn SIGINT/SIGTERM into a flag the main loop checks, so sessions close cleanly.

Usage in a process's ``main``::

    with ShutdownSignal() as stop, ZenohTransport.open(config) as transport:
        ...                      # declare subscribers, start the loop
        while not stop.wait(period_s):
            ...                  # one cycle

The first signal sets the event; the ``with`` blocks then undeclare and close on the
way out. A second signal raises ``KeyboardInterrupt`` in the main thread, for a process
that did not get out in time; the ``finally`` clauses still run.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Sequence
from types import FrameType, TracebackType
from typing import Any

SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)


class ShutdownSignal:
    """A context manager installing handlers for ``signals`` (main thread only).

    ``event`` is set by the first signal; ``received`` is its number. Leaving the
    context restores the previous handlers.
    """

    def __init__(self, signals: Sequence[signal.Signals] = SIGNALS,
                 event: threading.Event | None = None) -> None:  # fmt: skip
        self.signals = tuple(signals)
        self.event = event if event is not None else threading.Event()
        self.received: int | None = None
        self._previous: dict[signal.Signals, Any] = {}
        self._pipe = (-1, -1)
        """Read and write ends of the pipe from :meth:`_handle` to :meth:`_relay`."""

    @property
    def requested(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until a signal arrives or ``timeout`` [s] passes; whether one arrived."""
        return self.event.wait(timeout)

    def request(self) -> None:
        """Ask for shutdown from code (as a signal would)."""
        self.event.set()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        """Hand the signal to :meth:`_relay`: no lock is taken here.

        A Python signal handler runs in the main thread between two of its bytecodes,
        possibly inside ``event.wait()`` just as that thread holds the event's internal
        lock, which is not reentrant: ``event.set()`` here would then wait for its own
        thread forever, and the process would ignore SIGTERM (two agents of 20-agent
        runs did so in about 1,600 stops, and were killed). A byte down a pipe takes no
        lock.
        """
        del frame
        if self.received is not None or self.event.is_set():
            raise KeyboardInterrupt(f"second signal {signum}")
        self.received = signum
        try:
            os.write(self._pipe[1], b"!")
        except OSError:  # the pipe is full (a byte is already on its way) or closed
            pass

    def _relay(self, read_fd: int) -> None:
        """Set the event for each byte :meth:`_handle` writes, until the pipe closes."""
        try:
            while os.read(read_fd, 1):
                self.event.set()
        finally:
            os.close(read_fd)

    def install(self) -> ShutdownSignal:
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("signal handlers can only be installed from the main thread")
        read_fd, write_fd = os.pipe()
        os.set_blocking(write_fd, False)
        self._pipe = (read_fd, write_fd)
        threading.Thread(target=self._relay, args=(read_fd,), name="shutdown-signal",
                         daemon=True).start()  # fmt: skip
        for sig in self.signals:
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def restore(self) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous.clear()
        if self._pipe[1] >= 0:  # ends the relay thread (it closes its end)
            os.close(self._pipe[1])
            self._pipe = (-1, -1)

    def __enter__(self) -> ShutdownSignal:
        return self.install()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:  # fmt: skip
        self.restore()


def install_shutdown_handlers(event: threading.Event | None = None) -> threading.Event:
    """Install handlers for SIGINT and SIGTERM for the rest of the process; their event."""
    return ShutdownSignal(event=event).install().event


__all__ = ["SIGNALS", "ShutdownSignal", "install_shutdown_handlers"]
