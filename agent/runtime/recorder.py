"""The fleet recorder: ``unjam record --out run.mcap [--scenario FILE] [zenoh flags]``.

Subscribes to everything the fleet publishes (``unjam/<fleet>/**``) and writes one MCAP
file in the layout of :mod:`agent.wire.mcap_log` (one channel per topic, log time = the
wall-clock time of reception [ns]). What is written is admitted first
(:func:`~agent.wire.admission.admit_any`): the message its key implies, of the robot
its key names, no larger than its class may be, not stamped ahead of this clock; so a
pose published on an event or command key never lands in the log as ground truth.
Anything else is counted and logged, never written. The writer closes a chunk at least
every second, so a recorder killed with SIGKILL leaves a file readable up to its last
complete chunk; on SIGINT or SIGTERM it undeclares its subscriber, closes the session,
then finishes the file. With a stats file (``--stats-out``) it writes there, every
second and as it stops, how many messages it received and wrote (``received``) and
refused (``malformed``), so what reached it can be checked against what the log holds,
also for a recorder that was killed.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

from agent.errors import WireError
from agent.wire import keys
from agent.wire.admission import admit_any
from agent.wire.mcap_log import LogWriter
from agent.wire.messages import NO_ROBOT, Event, EventKind
from agent.wire.scene import LogScene

from .process_support import MalformedCounter, serve
from .transport import Handle, Transport
from .zenoh_config import ZenohSettings

log = logging.getLogger(__name__)

STATS_PERIOD_S = 0.5
"""How often the recorder writes its statistics file [s]."""

READY_DETAIL = "recorder"
"""``detail`` of the fleet-wide ``AGENT_STARTED`` event the recorder sends once it listens."""


class Recorder:
    """Writes every fleet message received on ``transport`` to ``writer`` (thread-safe)."""

    def __init__(self, transport: Transport, writer: LogWriter, *, fleet: str = keys.DEFAULT_FLEET,
                 clock: Callable[[], int] = time.time_ns,
                 stats_path: Path | None = None) -> None:  # fmt: skip
        self.transport = transport
        self.writer = writer
        self.fleet = fleet
        self.clock = clock
        self.malformed = MalformedCounter("recorder")
        self.received = 0
        self._lock = threading.Lock()
        self._handle: Handle | None = None
        self.stats_path = stats_path

    def start(self) -> None:
        self._handle = self.transport.subscribe(keys.fleet_expr(self.fleet), self._on_sample)
        ready = Event(robot_id=NO_ROBOT, stamp_ns=self.clock(), kind=EventKind.AGENT_STARTED,
                      detail=READY_DETAIL)  # fmt: skip
        self.transport.publish(keys.event_key(self.fleet, None), ready.encode())

    def _on_sample(self, key: str, payload: bytes) -> None:
        now = self.clock()
        try:
            message = admit_any(key, payload, now_ns=now)
        except WireError as exc:
            self.malformed.add(exc)
            return
        with self._lock:
            if self._handle is None:
                return
            self.writer.write(message, log_time_ns=now, data=payload)
            self.received += 1

    def run(self, stop: threading.Event) -> None:
        """Record until ``stop`` is set (the work happens in the transport's callbacks)."""
        while not stop.wait(STATS_PERIOD_S):
            self.write_stats(final=False)

    def write_stats(self, *, final: bool) -> None:
        """Write ``received`` and ``malformed`` to the stats file, if any (atomically)."""
        if self.stats_path is None:
            return
        with self._lock:
            data = {"received": self.received, "malformed": self.malformed.count,
                    "final": final}  # fmt: skip
        tmp = self.stats_path.with_name(self.stats_path.name + ".tmp")
        try:
            tmp.write_text(json.dumps(data), encoding="utf-8")
            os.replace(tmp, self.stats_path)
        except OSError as exc:
            log.warning("recorder statistics %s not written: %s", self.stats_path, exc)

    def stop(self) -> None:
        """Stop listening (the writer stays open for its owner to close)."""
        with self._lock:
            handle, self._handle = self._handle, None
        if handle is not None:
            handle.undeclare()
        self.write_stats(final=True)


def run_recorder(out: str | Path, settings: ZenohSettings, *, fleet: str = keys.DEFAULT_FLEET,
                 scene: LogScene | None = None, stats_path: Path | None = None) -> int:  # fmt: skip
    """The ``unjam record`` process, until SIGINT/SIGTERM; the file is finished last."""
    writer = LogWriter(out, source="recorder", scene=scene)
    try:
        return serve(settings, lambda transport: Recorder(transport, writer, fleet=fleet,
                                                          stats_path=stats_path))
    finally:
        writer.close()


__all__ = ["READY_DETAIL", "Recorder", "run_recorder"]
