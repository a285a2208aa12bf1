"""What every fleet process needs around its transport: session start-up, counters, the map.

- :func:`open_transport` opens a Zenoh session (retrying while a router starts, giving
  up when shutdown is requested) behind the :class:`Transport` interface;
- :class:`MalformedCounter` counts and logs bytes on a fleet topic that do not decode
  (the first few and then every power of two, so a flood cannot drown the log);
- :func:`scene_of` the :class:`LogScene` of a scenario, for every MCAP writer;
- :class:`DurationHistogram` running percentiles of ages and latencies in constant memory;
- :func:`rss_mb` a small measurement helper.
"""

from __future__ import annotations

import faulthandler
import logging
import math
import os
import resource
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Protocol, TypeVar

import numpy as np

from agent.errors import ConfigError, WireError
from agent.wire.messages import WireMessage
from agent.wire.scene import LogScene, SceneRobot
from sim_backend.mcap_observer import scene_stations
from sim_backend.scenario import Scenario

from .shutdown import ShutdownSignal
from .transport import Transport
from .zenoh_config import ZenohSettings, zenoh_problem

log = logging.getLogger(__name__)
_M = TypeVar("_M", bound=WireMessage)

CONNECT_TIMEOUT_S = 15.0
"""How long a process keeps trying to reach its router before giving up [s]."""


def open_transport(settings: ZenohSettings, stop: threading.Event | None = None, *,
                   timeout_s: float = CONNECT_TIMEOUT_S) -> Transport | None:  # fmt: skip
    """A :class:`ZenohTransport` on ``settings``; ``None`` if ``stop`` was set while waiting.

    Raises :class:`ConfigError` (naming the connection flags) when no session could be
    opened within ``timeout_s``.
    """
    import zenoh

    from .zenoh_transport import ZenohTransport

    deadline = time.monotonic() + timeout_s
    while stop is None or not stop.is_set():
        try:
            return ZenohTransport(zenoh.open(settings.to_config()))
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                problem = f"no Zenoh session after {timeout_s:g} s: {zenoh_problem(exc)}"
                raise ConfigError(field="--connect/--listen/--mode", problem=problem) from None
            if stop is not None:
                stop.wait(0.2)
            else:
                time.sleep(0.2)
    return None


class MalformedCounter:
    """Counts payloads that failed to decode; logs the 1st..5th, then every power of two."""

    def __init__(self, who: str) -> None:
        self.who = who
        self.count = 0
        self._lock = threading.Lock()

    def add(self, error: WireError) -> None:
        with self._lock:
            self.count += 1
            n = self.count
        if n <= 5 or (n & (n - 1)) == 0:
            log.warning("%s: dropped malformed message #%d: %s", self.who, n, error)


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


CLOCK_AHEAD_S = 0.1
"""[s] A message stamped further ahead of the receiver's clock than this comes from a
clock that disagrees (a message can only be older than the clock): the receiver logs it
once per robot and does not trust its stamp to order what follows (:func:`overtaken`)."""
CLOCK_AHEAD_NS = int(CLOCK_AHEAD_S * 1e9)


def overtaken(stamp_ns: int, latest_stamp_ns: int, latest_ahead_ns: int) -> bool:
    """Whether a message stamped ``stamp_ns`` is overtaken by the latest one held, stamped
    ``latest_stamp_ns`` and ``latest_ahead_ns`` ahead of the receiver's clock when it came.

    UDP-like: what a newer message overtook on the way is dropped. But a latest stamp
    from the future (a sender's clock that was ahead and then stepped back, a forged or
    corrupt stamp) never holds back what follows, or one such message would freeze a
    robot's wheels or hide a neighbour for as long as its stamp is ahead.
    """
    return stamp_ns < latest_stamp_ns and latest_ahead_ns <= CLOCK_AHEAD_NS


def decode_counted(cls: type[_M], key: str, payload: bytes,
                   counter: MalformedCounter) -> _M | None:  # fmt: skip
    """``cls.decode(payload)``, or ``None`` after counting and logging why it failed."""
    try:
        return cls.decode(payload, topic=key)  # type: ignore[return-value]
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
    return LogScene(
        name=scenario.name,
        bounds=scenario.world.bounds_rect,
        circles=tuple((c.center[0], c.center[1], c.radius) for c in scenario.circles),
        polygons=tuple(p.vertices for p in scenario.polygons),
        robots=tuple(
            SceneRobot(id=r.id, radius=r.radius, start=r.start, goal=r.goal,
                       footprint=r.footprint)
            for r in scenario.robots
        ),
        stations=scene_stations(scenario),
        extra={"source": scenario.source, "seed": scenario.seed,
               "shaping": scenario.shaping},
    )  # fmt: skip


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


class DurationHistogram:
    """Counts of durations [ms] in bins :data:`BIN_MS` wide up to :data:`LIMIT_MS`, and one
    bin above that: running percentiles over a whole run in constant memory.

    :meth:`add` is one integer increment (an agent adds a few ages every cycle); the
    percentiles come from the cumulative counts, exact to within a bin's width (numpy's
    linear interpolation between neighbouring ranks, each placed evenly inside its bin). Above
    the limit they interpolate up to the largest duration seen. Negative durations
    (clocks of two hosts a little apart) count as zero. :meth:`minus` gives the
    histogram of what was added after a :meth:`copy`, for windows inside a run.
    """

    BIN_MS = 0.5
    LIMIT_MS = 2000.0
    _BINS = int(LIMIT_MS / BIN_MS)
    _PER_MS = 1.0 / BIN_MS
    __slots__ = ("_bins", "counts", "max_ms", "total")

    def __init__(self) -> None:
        self.counts = np.zeros(self._BINS + 1, dtype=np.int64)
        self._bins = self.counts.data
        """The counts' buffer: :meth:`add` increments a plain int there (a numpy scalar
        round trip costs several times as much in a cycle that runs with cold caches)."""
        self.total = 0
        self.max_ms = 0.0

    def add(self, ms: float) -> None:
        if ms >= self.max_ms:
            self.max_ms = ms
        at = ms * self._PER_MS
        self._bins[self._BINS if at >= self._BINS else int(at) if at > 0 else 0] += 1
        self.total += 1

    def copy(self) -> DurationHistogram:
        other = DurationHistogram()
        other.counts[:] = self.counts
        other.total, other.max_ms = self.total, self.max_ms
        return other

    def minus(self, earlier: DurationHistogram) -> DurationHistogram:
        """What was added since ``earlier``, a :meth:`copy` of this histogram (its
        largest duration is known to within a bin, above the last bin as the whole
        histogram's largest)."""
        other = DurationHistogram()
        np.subtract(self.counts, earlier.counts, out=other.counts)
        other.total = self.total - earlier.total
        filled = np.flatnonzero(other.counts)
        top = (int(filled[-1]) + 1) * self.BIN_MS if filled.size else 0.0
        other.max_ms = min(self.max_ms, top) if top <= self.LIMIT_MS else self.max_ms
        return other

    def to_values(self, prefix: str) -> list[tuple[str, float]]:
        """The histogram as ``Metrics`` values: ``prefix/<bin's lower edge in ms>`` with its
        count, for the bins that are not empty, and ``prefix/max``."""
        filled = np.flatnonzero(self.counts)
        values = [(f"{prefix}/{b * self.BIN_MS:g}", float(self.counts[b])) for b in filled]
        return [*values, (f"{prefix}/max", self.max_ms)]

    @classmethod
    def from_values(cls, values: dict[str, float], prefix: str) -> DurationHistogram | None:
        """What :meth:`to_values` wrote under ``prefix``; ``None`` if there is none."""
        start = prefix + "/"
        if start + "max" not in values:
            return None
        h = cls()
        h.max_ms = values[start + "max"]
        for name, count in values.items():
            edge = name[len(start):]
            if name.startswith(start) and edge != "max":
                h.counts[min(round(float(edge) * cls._PER_MS), cls._BINS)] += int(count)
        h.total = int(h.counts.sum())
        return h

    def merge(self, other: DurationHistogram) -> None:
        """Add ``other``'s counts to these (the fleet's from its agents')."""
        self.counts += other.counts
        self.total += other.total
        self.max_ms = max(self.max_ms, other.max_ms)

    def percentiles(self, qs: Sequence[float]) -> list[float]:
        """The ``qs``-th percentiles [ms], NaN when empty."""
        if self.total == 0:
            return [math.nan] * len(qs)
        cum = np.cumsum(self.counts)

        def at(rank: int) -> float:
            """The ``rank``-th smallest duration (0-based), placed evenly inside its bin
            (the largest is known exactly)."""
            if rank >= self.total - 1:
                return self.max_ms
            b = int(np.searchsorted(cum, rank, side="right"))
            before = int(cum[b - 1]) if b else 0
            lo = b * self.BIN_MS
            width = self.BIN_MS if b < self._BINS else max(self.max_ms - lo, 0.0)
            return min(lo + (rank - before + 0.5) / int(self.counts[b]) * width, self.max_ms)

        out = []
        for q in qs:
            rank = q / 100.0 * (self.total - 1)  # numpy's linear method between neighbours
            below = math.floor(rank)
            low = at(below)
            out.append(low if rank == below else low + (rank - below) * (at(below + 1) - low))
        return out

__all__ = [
    "CONNECT_TIMEOUT_S",
    "PARENT_ENV",
    "STACKS_SIGNAL",
    "DurationHistogram",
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
