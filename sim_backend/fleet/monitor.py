"""What ``unjam run`` hears of its fleet while it runs (:class:`FleetMonitor`)."""

from __future__ import annotations

import threading
from collections.abc import Sequence

from agent.runtime.transport import Handle, Transport
from agent.wire import keys
from agent.wire.messages import NO_ROBOT, Event, EventKind, Metrics, RobotState


class FleetMonitor:
    """What the orchestrator follows: readiness events, latest states, liveliness, the
    agents' metrics (``metrics``, their last statistics in ``final``), collisions."""

    def __init__(self, transport: Transport, fleet: str, robot_ids: Sequence[int], *,
                 follow_states: bool = True) -> None:  # fmt: skip
        self.lock = threading.Lock()
        self.ready: set[str] = set()
        self.states: dict[int, RobotState] = {}
        self.alive: set[int] = set()
        self.stopped: set[int] = set()
        self.final: set[int] = set()
        """Agents whose last statistics (``final`` metrics) arrived."""
        self.collisions = 0
        self.received = 0
        self.metrics: dict[int, dict[str, float]] = {}
        self.handles: list[Handle] = [
            transport.subscribe(keys.all_events_expr(fleet), self._on_event),
            transport.subscribe_liveliness(keys.all_alive_expr(fleet), self._on_alive),
        ]
        if follow_states:  # every state of the fleet: only when progress or completion needs it
            self.handles.append(transport.subscribe(keys.all_states_expr(fleet), self._on_state))
        self._robot_ids = frozenset(robot_ids)
        self.handles.append(transport.subscribe(keys.all_metrics_expr(fleet), self._on_metrics))

    def said_goodbye(self, robots: set[int]) -> bool:
        """Whether every one of ``robots`` sent both its ``AGENT_STOPPED`` event and its
        last statistics (they come on two subscriptions, so in either order)."""
        with self.lock:
            return robots <= self.stopped and robots <= self.final

    def _on_metrics(self, key: str, payload: bytes) -> None:
        try:
            metrics = Metrics.decode(payload, topic=key)
        except ValueError:
            return
        if metrics.robot_id not in self._robot_ids:  # fleet-wide, or not of this run
            return
        values = metrics.as_dict()
        with self.lock:
            self.metrics[metrics.robot_id] = values
            if values.get("final"):
                self.final.add(metrics.robot_id)

    def _on_event(self, key: str, payload: bytes) -> None:
        try:
            event = Event.decode(payload, topic=key)
        except ValueError:
            return
        with self.lock:
            if event.kind == EventKind.AGENT_STARTED and event.robot_id == NO_ROBOT:
                self.ready.add(event.detail)
            elif event.kind == EventKind.AGENT_STOPPED:
                self.stopped.add(event.robot_id)
            elif event.kind == EventKind.COLLISION:
                self.collisions += 1

    def _on_state(self, key: str, payload: bytes) -> None:
        try:
            state = RobotState.decode(payload, topic=key)
        except ValueError:
            return
        with self.lock:
            self.states[state.robot_id] = state
            self.received += 1

    def _on_alive(self, key: str, alive: bool) -> None:
        try:
            rid = keys.parse_key(key).robot_id
        except ValueError:
            return
        if rid is None:
            return
        with self.lock:
            (self.alive.add if alive else self.alive.discard)(rid)

    def close(self) -> None:
        for handle in self.handles:
            handle.undeclare()
