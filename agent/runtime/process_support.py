"""What every fleet process needs around its transport: session start-up, counters, the map.

- :func:`open_transport` opens a Zenoh session (retrying while a router starts, giving
  up when shutdown is requested) behind the :class:`Transport` interface;
- :class:`MalformedCounter` counts and logs bytes on a fleet topic that do not decode
  (the first few and then every power of two, so a flood cannot drown the log);
- :func:`scene_of` the :class:`LogScene` of a scenario, for every MCAP writer;
- :func:`rss_mb` a small measurement helper.
"""

from __future__ import annotations

import faulthandler
import logging
import os
import resource
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any, Protocol, TypeVar

from agent.errors import ConfigError, WireError
from agent.scenario import Scenario
from agent.scenario.scene import log_scene
from agent.wire.admission import OversizedMessage, admit
from agent.wire.messages import WireMessage
from agent.wire.scene import LogScene

from .shutdown import ShutdownSignal
from .transport import Transport
from .zenoh_config import ZenohSettings, zenoh_problem

log = logging.getLogger(__name__)
_M = TypeVar("_M", bound=WireMessage)

Clock = Callable[[], int]
"""Fleet clock [ns] (``time.time_ns`` in distributed runs: stamps are compared across
processes on one host or on hosts kept in sync by NTP/PTP)."""

CONNECT_TIMEOUT_S = 15.0
"""How long a process keeps trying to reach its router before giving up [s]."""
REFUSED_TIMEOUT_S = 2.0
"""How long a process keeps trying a router that is up but refuses its session at once
(it authenticates, :func:`~agent.runtime.credentials.refusal_hint`) [s]."""
REFUSAL_S = 1.0
"""[s] A failed attempt that took less than this was refused; a slower one (a handshake
that timed out on a loaded machine) counts towards :data:`CONNECT_TIMEOUT_S` only."""


def open_transport(settings: ZenohSettings, stop: threading.Event | None = None, *,
                   timeout_s: float = CONNECT_TIMEOUT_S) -> Transport | None:  # fmt: skip
    """A :class:`ZenohTransport` on ``settings``; ``None`` if ``stop`` was set while waiting.

    Raises :class:`ConfigError` (naming the connection flags) when no session could be
    opened within ``timeout_s``, or (naming ``--credentials``) within
    :data:`REFUSED_TIMEOUT_S` when the router is up and refuses the session.
    """
    import zenoh

    from .credentials import FLAG, refusal_hint
    from .zenoh_transport import ZenohTransport

    deadline = time.monotonic() + timeout_s
    refused_since: float | None = None  # the first of the refusals in a row
    while stop is None or not stop.is_set():
        tried = time.monotonic()
        try:
            return ZenohTransport(zenoh.open(settings.to_config()))
        except zenoh.ZError as exc:
            now = time.monotonic()
            refused_since = (refused_since or tried) if now - tried < REFUSAL_S else None
            if refused_since is not None and now - refused_since > REFUSED_TIMEOUT_S:
                hint = refusal_hint(settings.connect, settings.cfg)
                if hint is not None:
                    raise ConfigError(field=FLAG, problem=hint) from None
            if now > deadline:
                problem = f"no Zenoh session after {timeout_s:g} s: {zenoh_problem(exc)}"
                raise ConfigError(field="--connect/--listen/--mode", problem=problem) from None
            if stop is not None:
                stop.wait(0.2)
            else:
                time.sleep(0.2)
    return None


class MalformedCounter:
    """Counts payloads refused on arrival (:func:`~agent.wire.admission.admit`); logs the
    1st..5th, then every power of two, and an oversized payload once (``oversized`` counts
    them: a flood of large payloads costs one log line, and no decoding)."""

    def __init__(self, who: str) -> None:
        self.who = who
        self.count = 0
        self.oversized = 0
        self._lock = threading.Lock()

    def add(self, error: WireError) -> None:
        big = isinstance(error, OversizedMessage)
        with self._lock:
            self.count += 1
            n = self.count
            if big:
                self.oversized += 1
            first_big = big and self.oversized == 1
        if first_big:
            log.warning("%s: dropping oversized messages (counted, said once): %s", self.who,
                        error)  # fmt: skip
        elif not big and (n <= 5 or (n & (n - 1)) == 0):
            log.warning("%s: dropped message #%d: %s", self.who, n, error)


PARENT_ENV = "UNJAM_PARENT_PID"
"""Environment variable naming the process whose death should stop this one."""


def watch_parent(stop: threading.Event, period_s: float = 0.5) -> None:
    """Set ``stop`` when the process named by ``$UNJAM_PARENT_PID`` is gone.

    An orchestrator killed with SIGKILL cannot stop its children; this way they notice
    (they are re-parented) and shut down cleanly instead of running on as orphans.
    """
    text = os.environ.get(PARENT_ENV, "")
    if not text.isdigit():
        return
    parent = int(text)

    def watch() -> None:
        while not stop.wait(period_s):
            if os.getppid() != parent:
                log.warning("parent process %d is gone: shutting down", parent)
                stop.set()

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


class Node(Protocol):
    """A fleet process's body: declare, loop until ``stop``, undeclare."""

    def start(self) -> None: ...

    def run(self, stop: threading.Event) -> None: ...

    def stop(self) -> None: ...


STACKS_SIGNAL = signal.SIGUSR1
"""The signal on which a fleet process writes every thread's Python stack to stderr
(:func:`serve`; ``kill -USR1 PID``). It is written from the signal itself, so it comes
even from a process whose main thread is stuck in native code, where no Python signal
handler runs and SIGTERM cannot stop it: ``unjam run`` sends it to a child that has not
left in time before it kills it, and the stacks end up in the child's log."""


def serve(settings: ZenohSettings, build: Callable[[Transport], Node], *,
          wrap: Callable[[Transport], Transport] | None = None) -> int:  # fmt: skip
    """Run the node ``build`` makes on a Zenoh session until SIGINT/SIGTERM.

    ``wrap`` puts something (a :class:`LossyLink`) between the session and the node.
    On every exit path the node stops (undeclaring what it declared) and then the
    transport closes, which undeclares the rest and closes the session.
    """
    faulthandler.register(STACKS_SIGNAL, all_threads=True)
    with ShutdownSignal() as stop:
        watch_parent(stop.event)
        session = open_transport(settings, stop.event)
        if session is None:
            return 0
        transport = session if wrap is None else wrap(session)
        try:
            node = build(transport)
            try:
                node.start()
                node.run(stop.event)
            finally:
                node.stop()
        finally:
            transport.close()
            session.close()
    return 0


def overtaken(stamp_ns: int, latest_stamp_ns: int) -> bool:
    """Whether a message stamped ``stamp_ns`` is overtaken by the latest one held, stamped
    ``latest_stamp_ns``: UDP-like, what a newer message overtook on the way is dropped.
    A stamp from the future cannot hold back what follows for longer than
    :data:`~agent.wire.admission.CLOCK_AHEAD_S`: one further ahead was never admitted."""
    return stamp_ns < latest_stamp_ns


def decode_counted(cls: type[_M], key: str, payload: bytes, counter: MalformedCounter, *,
                   now_ns: int | None = None) -> _M | None:  # fmt: skip
    """The ``cls`` message ``key`` carries, admitted (:func:`~agent.wire.admission.admit`:
    bounded, agreeing with the key, not stamped ahead of ``now_ns``), or ``None`` after
    counting and logging why it was refused."""
    try:
        return admit(key, payload, cls, now_ns=now_ns)
    except WireError as exc:
        counter.add(exc)
        return None


def first_robots(scenario: Scenario, count: int | None) -> Scenario:
    """``scenario`` with only its first ``count`` robots (all of them for ``None``)."""
    if count is None:
        return scenario
    if not 1 <= count <= len(scenario.robots):
        raise ConfigError(field="--robots", problem=f"{count} is not in 1..{len(scenario.robots)}")
    return replace(scenario, robots=scenario.robots[:count])


def scene_of(scenario: Scenario) -> LogScene:
    """The map of ``scenario`` as stored in MCAP logs (bounds, obstacles, starts, goals)."""
    return log_scene(scenario, extra={"source": scenario.source, "seed": scenario.seed,
                                      "shaping": scenario.shaping,
                                      "method": scenario.method})


def rss_mb() -> float:
    """Resident set size of this process now [MB] (peak RSS where /proc is missing)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def cpu_seconds() -> float:
    """User + system CPU time of this process so far [s]."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


__all__ = [
    "CONNECT_TIMEOUT_S",
    "PARENT_ENV",
    "STACKS_SIGNAL",
    "Clock",
    "MalformedCounter",
    "Node",
    "cpu_seconds",
    "decode_counted",
    "first_robots",
    "open_transport",
    "rss_mb",
    "scene_of",
    "serve",
    "watch_parent",
]


def stop_process(proc: subprocess.Popen[Any], timeout_s: float = 30.0) -> int:
    """Ask ``proc`` to stop (SIGTERM), kill it if it has not exited within ``timeout_s``,
    and reap it; its exit status."""
    proc.terminate()
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


class Alive(Protocol):
    """Anything that can say whether it still runs (a child process)."""

    def alive(self) -> bool: ...


def wait_until(condition: Callable[[], object], deadline_s: float, stop: threading.Event,
               *, also: Sequence[Alive] = ()) -> bool:  # fmt: skip
    """Poll ``condition()`` until true (``True``), or until the deadline, a stop request
    or the death of one of ``also`` (``False``)."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end and not stop.is_set():
        if condition():
            return True
        if any(not c.alive() for c in also):
            return False
        stop.wait(0.05)
    return bool(condition())
