"""The :class:`~agent.runtime.transport.Transport` over a Zenoh session.

Every subscriber, liveliness token and publisher declared here is tracked, and
:meth:`ZenohTransport.close` undeclares them all before closing the session: a Python
callback subscriber left open keeps the interpreter from exiting. Use it as a context
manager, or call ``close()`` in a ``finally``.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import zenoh

from agent.wire import keys

from .transport import (
    QUEUE_CAPACITY,
    Callback,
    Handle,
    LivelinessCallback,
    SourcedCallback,
    Transport,
)

PUBLISHER_CACHE = 64
"""Declared publishers kept per session (least recently used are undeclared)."""
FLUSH_TIMEOUT_S = 1.0
"""At most this long, closing waits for what was sent reliably to be taken in [s]."""
RECEIVED_KEYS = 64
"""Concrete keys of received samples a session keeps declared (:class:`KeyDeclarations`)."""
NEW_KEYS_PER_POLL = 8
"""At most this many received keys are declared per :meth:`ZenohTransport.poll` (a
publisher that puts on ever new keys costs a declaration each, so their number is bounded)."""
KEY_IDLE_S = 5.0
"""[s] A declared key is let go for a new one only once nothing has arrived on it this long."""


class KeyDeclarations:
    """The concrete keys of samples that arrive on queued wildcard subscriptions, each
    declared to the session (``Session.declare_keyexpr``) once it has been received.

    A sample on a key that its receiving session never declared is matched against
    every subscription of the session (with an agent's 30 cell subscriptions, about a
    third of what a state costs its Zenoh thread, bench/RESULTS.md); once the key is
    declared, the router sends the key's next samples under the declared key's id, whose
    subscribers the session has looked up once. At most ``capacity`` keys are declared,
    and at most :data:`NEW_KEYS_PER_POLL` per poll; when all are taken, the least
    recently received is let go for a new one if nothing arrived on it for
    :data:`KEY_IDLE_S` (a sample the router sent under its id just before it heard of
    that would be lost: so only a key that is no longer used goes), else the new key
    stays undeclared (its samples still arrive, matched the slow way). Only the polling
    thread calls :meth:`seen`.
    """

    __slots__ = ("_budget", "_declared", "_last", "_now", "_session", "capacity")

    def __init__(self, session: zenoh.Session, capacity: int = RECEIVED_KEYS) -> None:
        self._session = session
        self.capacity = capacity
        self._declared: dict[str, zenoh.KeyExpr] = {}
        self._last: dict[str, float] = {}
        """When a sample last arrived on each declared key (monotonic [s], of its poll)."""
        self._now = time.monotonic()
        self._budget = NEW_KEYS_PER_POLL

    def __len__(self) -> int:
        return len(self._declared)

    def __contains__(self, key: object) -> bool:
        return key in self._declared

    def refill(self, now_s: float) -> None:
        """A new poll at ``now_s`` (monotonic): :data:`NEW_KEYS_PER_POLL` more keys may be
        declared."""
        self._now = now_s
        self._budget = NEW_KEYS_PER_POLL

    def seen(self, key: str) -> None:
        """A sample arrived on concrete ``key``: declare it if it is not yet."""
        last = self._last
        if key in last:
            last[key] = self._now
            return
        if self._budget <= 0:
            return
        declared = self._declared
        if len(declared) >= self.capacity:
            oldest = min(last, key=last.__getitem__)
            if self._now - last[oldest] < KEY_IDLE_S:
                return  # every declared key is in use
            del last[oldest]
            expr = declared.pop(oldest)
            _quietly(lambda: self._session.undeclare(expr))
        self._budget -= 1
        try:
            declared[key] = self._session.declare_keyexpr(key)
        except zenoh.ZError:
            return  # the session closed meanwhile: nothing to declare on
        last[key] = self._now

    def clear(self) -> None:
        """Forget every declaration (the session undeclares them as it closes)."""
        self._declared.clear()
        self._last.clear()


class ZenohTransport(Transport):
    """Zenoh behind the narrow transport interface.

    ``session`` an open Zenoh session, closed by :meth:`close` (``owns_session=False``
    leaves it open); ``express`` sends each message at once instead of letting Zenoh
    batch them (lower latency, more CPU). Puts use congestion control ``DROP``: a
    saturated link loses messages rather than blocking the control loop (``reliable``
    ones ``BLOCK``, which Zenoh bounds by ``wait_before_close``). Every put carries
    Zenoh's source info, the publisher's id, so that a subscriber can tell who sent it
    (:meth:`subscribe_sourced`: the session's id).
    """

    def __init__(self, session: zenoh.Session, *, owns_session: bool = True,
                 express: bool = False) -> None:  # fmt: skip
        self.session = session
        self._owns = owns_session
        self._express = express
        self._lock = threading.RLock()
        self._declared: list[Handle] = []
        self._publishers: OrderedDict[str, zenoh.Publisher] = OrderedDict()
        self._queued: dict[int, tuple[zenoh.Subscriber[Any],
                                      Callable[[zenoh.Sample], None]]] = {}  # fmt: skip
        self._next_queue = 0
        self.received_keys = KeyDeclarations(session)
        self._closed = False
        self.callback_errors = 0
        self.published = 0
        self._reliable_sent = False

    @classmethod
    def open(cls, config: zenoh.Config, *, express: bool = False) -> ZenohTransport:
        """Open a session with ``config`` (see :mod:`agent.runtime.zenoh_config`)."""
        return cls(zenoh.open(config), express=express)

    @property
    def closed(self) -> bool:
        return self._closed

    def _track(self, undeclare: Callable[[], None]) -> Handle:
        handle = Handle(undeclare)
        with self._lock:
            if self._closed:
                handle.undeclare()
                raise RuntimeError("transport is closed")
            self._declared = [h for h in self._declared if h.active]
            self._declared.append(handle)
        return handle

    def _publisher(self, key: str) -> zenoh.Publisher:
        """The declared publisher of ``key`` (declared on first use; call with the lock)."""
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.DROP, express=self._express
            )
            self._publishers[key] = publisher
            if len(self._publishers) > PUBLISHER_CACHE:
                _, oldest = self._publishers.popitem(last=False)
                oldest.undeclare()  # type: ignore[no-untyped-call]
        else:
            self._publishers.move_to_end(key)
        return publisher

    def publish(self, key: str, payload: bytes, *, reliable: bool = False) -> None:
        with self._lock:
            if self._closed:
                return
            publisher = self._publisher(key)
            self.published += 1
            source = zenoh.SourceInfo(publisher.id, self.published)
        try:
            if reliable:  # seldom: a put of its own, congestion control BLOCK
                self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK,
                                 source_info=source)  # fmt: skip
                self._reliable_sent = True
            else:
                publisher.put(payload, source_info=source)
        except zenoh.ZError:
            if not self._closed:
                raise
            # Closed by another thread meanwhile: a dead radio, as documented.

    def matched(self, key: str) -> bool:
        """Whether Zenoh knows of a subscriber to ``key`` (the publisher's matching
        status: ``False`` while the router is out of reach)."""
        with self._lock:
            if self._closed:
                return False
            publisher = self._publisher(key)
        try:
            status: object = publisher.matching_status
        except zenoh.ZError:
            return False
        # zenoh-python 1.10 gives a MatchingStatus (its stub says bool, always truthy)
        return bool(getattr(status, "matching", status))

    def subscribe(self, key_expr: str, callback: Callback, *, queued: bool = False,
                  remote: bool = False) -> Handle:  # fmt: skip
        """A callback subscriber, or with ``queued`` one on a ring channel that
        :meth:`poll` drains (Zenoh's callbacks run on a thread of their own per
        subscriber; draining in the owner's loop saves that hand-over), declaring the
        keys of what arrives on a wildcard (:class:`KeyDeclarations`). ``remote``:
        samples of other sessions only (``Locality.REMOTE``)."""
        if _wild(key_expr):
            if not queued:
                return self._subscribe(key_expr, lambda sample: callback(
                    str(sample.key_expr), sample.payload.to_bytes()), queued, remote)
            seen = self.received_keys.seen

            def deliver(sample: zenoh.Sample) -> None:
                key = str(sample.key_expr)
                seen(key)
                callback(key, sample.payload.to_bytes())

            return self._subscribe(key_expr, deliver, queued, remote)
        # every sample of a key without wildcards has that key: no need to format it anew
        return self._subscribe(key_expr, lambda sample: callback(
            key_expr, sample.payload.to_bytes()), queued, remote)

    def subscribe_sourced(self, key_expr: str, callback: SourcedCallback, *,
                          queued: bool = False) -> Handle:  # fmt: skip
        """:meth:`subscribe`, the callback also given the id of the publishing session
        (from the sample's source info; ``""`` if its publisher gave none)."""

        def call(sample: zenoh.Sample) -> None:
            info = sample.source_info
            source = "" if info is None else str(info.source_id.zid)
            callback(str(sample.key_expr), sample.payload.to_bytes(), source)

        return self._subscribe(key_expr, call, queued, False)

    def _subscribe(self, key_expr: str, deliver: Callable[[zenoh.Sample], None], queued: bool,
                   remote: bool) -> Handle:  # fmt: skip
        origin = zenoh.Locality.REMOTE if remote else zenoh.Locality.ANY

        def on_sample(sample: zenoh.Sample) -> None:
            self._call(deliver, sample)

        self._check_open()
        if not queued:
            callback_subscriber = self.session.declare_subscriber(key_expr, on_sample,
                                                                  allowed_origin=origin)
            return self._track(callback_subscriber.undeclare)
        subscriber = self.session.declare_subscriber(
            key_expr, zenoh.handlers.RingChannel(QUEUE_CAPACITY), allowed_origin=origin
        )
        with self._lock:
            token = self._next_queue
            self._next_queue += 1
            self._queued[token] = (subscriber, deliver)

        def undeclare() -> None:
            with self._lock:
                self._queued.pop(token, None)
            subscriber.undeclare()  # type: ignore[no-untyped-call]

        return self._track(undeclare)

    def poll(self) -> int:
        """Run, on this thread, the callbacks of every sample the queued subscribers hold."""
        with self._lock:
            if self._closed:
                return 0
            queued = list(self._queued.values())
        self.received_keys.refill(time.monotonic())
        count = 0
        for subscriber, deliver in queued:
            try:
                while (sample := subscriber.try_recv()) is not None:
                    self._call(deliver, sample)
                    count += 1
            except zenoh.ZError:
                continue  # undeclared by another thread meanwhile: nothing more to take
        return count

    def declare_liveliness(self, key: str) -> Handle:
        self._check_open()
        return self._track(self.session.liveliness().declare_token(key).undeclare)

    def subscribe_liveliness(
        self, key_expr: str, callback: LivelinessCallback, *, history: bool = True
    ) -> Handle:
        def on_sample(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            self._call(callback, str(sample.key_expr), alive)

        self._check_open()
        subscriber = self.session.liveliness().declare_subscriber(
            key_expr, on_sample, history=history
        )
        return self._track(subscriber.undeclare)

    def alive_tokens(self, key_expr: str, timeout_s: float = 5.0) -> list[str]:
        """The keys of the liveliness tokens alive under ``key_expr`` now (a query that
        ends with the router's final reply, or ``timeout_s``)."""
        self._check_open()
        found: list[str] = []
        try:
            for reply in self.session.liveliness().get(key_expr, timeout=timeout_s):
                if reply.ok is not None:
                    found.append(str(reply.ok.key_expr))
        except zenoh.ZError:
            pass  # no link to ask over: nothing known to be alive
        return sorted(found)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("transport is closed")

    def close(self) -> None:
        """Undeclare subscribers, tokens and publishers, then close the session."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            declared, self._declared = self._declared, []
            self._queued.clear()
            self.received_keys.clear()
            publishers = list(self._publishers.values())
            self._publishers.clear()
        try:
            if self._reliable_sent and self._owns:
                self._round_trip()
            for handle in reversed(declared):
                _quietly(handle.undeclare)
            for publisher in publishers:
                _quietly(publisher.undeclare)
        finally:
            if self._owns:
                self.session.close()  # type: ignore[no-untyped-call]

    def _round_trip(self, timeout_s: float = FLUSH_TIMEOUT_S) -> None:
        """Wait until whoever this session talks to has what it sent (or ``timeout_s``).

        A session closed right after a put can lose what is still queued on its link (a
        fleet of 50 stopping at once lost a few agents' last words that way). A liveliness
        query answered from the other side comes back only after everything sent before
        it on the link, which Zenoh delivers in order, was taken in there.
        """
        try:
            replies = self.session.liveliness().get(keys.ROUND_TRIP_EXPR, timeout=timeout_s)
            for _ in replies:
                pass  # the query ends with the other side's final reply, or the timeout
        except zenoh.ZError:
            pass  # no link left to wait on


def _wild(key_expr: str) -> bool:
    """Whether ``key_expr`` has a wildcard chunk (``*``, ``**``) or a ``$*`` in a chunk,
    so it matches keys other than itself."""
    return "*" in key_expr


def _quietly(undeclare: Callable[[], object]) -> None:
    try:
        undeclare()
    except zenoh.ZError:
        pass  # already gone with its session; nothing left to release


__all__ = ["KEY_IDLE_S", "NEW_KEYS_PER_POLL", "PUBLISHER_CACHE", "RECEIVED_KEYS",
           "KeyDeclarations", "ZenohTransport"]
