"""Real Zenoh sessions on loopback (scouting off), the shared flags, and clean shutdown."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from agent.errors import ConfigError
from agent.runtime.process_support import stop_process
from agent.runtime.shutdown import ShutdownSignal
from agent.runtime.transport import LinkModel, LossyLink
from agent.runtime.zenoh_config import (
    FLEET_LINK_CFG,
    SHM_KEY,
    ZenohSettings,
    add_zenoh_args,
    free_tcp_port,
    loopback_endpoint,
    open_router,
    open_session,
    settings_from_args,
    zenoh_config_from_args,
)
from agent.runtime.zenoh_transport import (
    KEY_IDLE_S,
    NEW_KEYS_PER_POLL,
    KeyDeclarations,
    ZenohTransport,
)
from agent.wire import keys
from agent.wire.admission import MAX_MESSAGE_BYTES
from agent.wire.messages import MocapPose, decode

ROOT = Path(__file__).resolve().parents[1]


def wait_for(condition: Callable[[], bool], timeout_s: float = 20.0,
             poke: Callable[[], None] | None = None) -> bool:  # fmt: skip
    """Poll ``condition`` (calling ``poke`` each round, e.g. to republish) until a deadline."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        if poke is not None:
            poke()
        time.sleep(0.02)
    return True


def setting(config: zenoh.Config, key: str) -> object:
    return json.loads(config.get_json(key))


@pytest.fixture
def router_port() -> Iterator[int]:
    port = free_tcp_port()
    router = open_router(port)
    try:
        yield port
    finally:
        router.close()


def client(port: int) -> ZenohTransport:
    return ZenohTransport(open_session(ZenohSettings.client_of(loopback_endpoint(port)).to_config(),
                                       timeout_s=20))  # fmt: skip


def test_two_sessions_exchange_messages_through_a_router(router_port: int) -> None:
    with client(router_port) as agent, client(router_port) as backend:
        got: list[tuple[str, bytes]] = []
        agent.subscribe(keys.mocap_key("t", 3), lambda k, p: got.append((k, p)))
        pose = MocapPose(robot_id=3, stamp_ns=time.time_ns(), seq=1, x=1.0, y=2.0)
        publish = lambda: backend.publish(keys.mocap_key("t", 3), pose.encode())  # noqa: E731
        assert wait_for(lambda: bool(got), poke=publish)
        key, payload = got[0]
        assert key == "unjam/t/mocap/3" and decode(payload) == pose
        backend.publish(keys.mocap_key("t", 4), pose.encode())  # not subscribed
        last = MocapPose(robot_id=3, stamp_ns=time.time_ns(), seq=2, x=1.0, y=2.0).encode()
        backend.publish(keys.mocap_key("t", 3), last)  # one link, in order: after robot 4's
        assert wait_for(lambda: any(p == last for _, p in got),
                        poke=lambda: backend.publish(keys.mocap_key("t", 3), last))
        assert all(k == "unjam/t/mocap/3" for k, _ in got)


def test_sourced_subscriptions_name_the_publishing_session(router_port: int) -> None:
    """Each put carries its publisher's id: a sourced subscriber tells two senders apart,
    reliable puts and queued subscriptions alike."""
    with client(router_port) as backend, client(router_port) as a, client(router_port) as b:
        got: list[tuple[str, str]] = []
        backend.subscribe_sourced(keys.all_cmds_expr("t"), lambda k, p, s: got.append((k, s)))
        key = keys.cmd_key("t", 1)
        assert wait_for(lambda: bool(got), poke=lambda: a.publish(key, b"a"))
        assert wait_for(lambda: str(b.session.zid()) in {s for _, s in got},
                        poke=lambda: b.publish(key, b"b", reliable=True))  # fmt: skip
        assert {s for _, s in got} == {str(a.session.zid()), str(b.session.zid())}


def test_reliable_puts_arrive_whole_and_stop_with_the_session(router_port: int) -> None:
    """A reliable message as big as a fleet message may be (an agent's last words) arrives
    whole; once closed, a transport's puts, reliable or not, are no-ops rather than
    errors."""
    with client(router_port) as agent, client(router_port) as monitor:
        got: list[bytes] = []
        monitor.subscribe(keys.metrics_key("t", 3), lambda k, p: got.append(p))
        big = bytes(range(256)) * (MAX_MESSAGE_BYTES // 256)
        poke = lambda: agent.publish(keys.metrics_key("t", 3), big, reliable=True)  # noqa: E731
        assert wait_for(lambda: bool(got), poke=poke)
        assert all(p == big for p in got)
        agent.close()
        sent = agent.published
        agent.publish(keys.metrics_key("t", 3), big, reliable=True)
        agent.publish(keys.metrics_key("t", 3), big)
        assert agent.published == sent


def test_fleet_link_settings_carry_big_messages_to_and_from_default_sessions(
    router_process: int,
) -> None:
    """A run's agents use 8 KiB batches (:data:`FLEET_LINK_CFG`), its router and other
    processes Zenoh's defaults; a message bigger than a batch is fragmented and arrives
    whole, both ways, between an agent and another process. Toward an agent it is 12 KB
    (two batches): the router's one thread holds at most its queue of two batches toward
    a link (see FLEET_LINK_CFG); an agent is never sent more than a few hundred bytes."""
    config = ZenohSettings.client_of(cfg=FLEET_LINK_CFG).to_config()
    assert all(setting(config, key) == int(value) for key, value in FLEET_LINK_CFG)
    port = router_process
    fleet_end = ZenohSettings.client_of(loopback_endpoint(port), cfg=FLEET_LINK_CFG)

    def arrives_whole(sender: ZenohTransport, receiver: ZenohTransport, key: str,
                      big: bytes) -> bool:  # fmt: skip
        got: list[bytes] = []
        receiver.subscribe(key, lambda k, p: got.append(p))
        probe = lambda: sender.publish(key, b"probe")  # noqa: E731
        assert wait_for(lambda: bool(got), poke=probe)  # the route is up
        got.clear()
        send = lambda: sender.publish(key, big, reliable=True)  # noqa: E731
        return wait_for(lambda: big in got, poke=send) and all(p in (big, b"probe") for p in got)

    with ZenohTransport(open_session(fleet_end.to_config(), timeout_s=20)) as fleet, \
            client(port) as default:  # fmt: skip
        two_batches = bytes(range(256)) * 48  # 12 KB
        assert arrives_whole(default, fleet, keys.metrics_key("t", 1), two_batches)
        largest = bytes(range(256)) * (MAX_MESSAGE_BYTES // 256)  # 16 KiB: three batches
        assert arrives_whole(fleet, default, keys.metrics_key("t", 2), largest)


def test_a_router_drops_oversized_puts_and_keeps_forwarding(router_port: int) -> None:
    """A reliable BLOCK put of 1 MB on a state key (a hostile client) is dropped by the
    router as it arrives: the states after it still come, and it never does."""
    import zenoh

    hostile_config = zenoh.Config()
    for key, value in (("mode", '"client"'), ("scouting/multicast/enabled", "false"),
                       ("connect/endpoints", f'["{loopback_endpoint(router_port)}"]')):
        hostile_config.insert_json5(key, value)  # a plain client: Zenoh's defaults
    key = keys.state_key("t", (0, 0), 1)
    with client(router_port) as agent, client(router_port) as neighbour, \
            zenoh.open(hostile_config) as hostile:  # fmt: skip
        got: list[int] = []
        neighbour.subscribe(key, lambda k, p: got.append(len(p)))
        assert wait_for(lambda: bool(got), poke=lambda: agent.publish(key, b"state"))
        for _ in range(6):
            hostile.put(key, bytes(1_000_000), congestion_control=zenoh.CongestionControl.BLOCK)
        got.clear()
        assert wait_for(lambda: len(got) >= 20, poke=lambda: agent.publish(key, b"state"))
        assert set(got) == {5}


def test_last_words_sent_reliably_arrive_although_the_session_closes_at_once(
    router_process: int,
) -> None:
    """20 sessions at once each send one reliable 1 KB message (an agent's last statistics
    on the bus are ~0.7 KB) and close straight away, as a fleet's agents do when stopped
    together, and every message arrives. (The loss the closing round trip prevents shows
    with separate processes on a loaded machine: 50 agent processes stopped at once lost
    3 agents' last words without it, none with it. In one process, as here, it does not
    show.) The router is an ``unjam router`` process on a fleet's Zenoh runtime, as in a
    run. With 300 KB each, such a router loses most of it: see ``FLEET_ZENOH_RUNTIME``."""
    router_port = router_process
    with client(router_port) as monitor:
        got: set[bytes] = set()
        monitor.subscribe(keys.all_metrics_expr("t"), lambda k, p: got.add(p[:2]))
        probe = client(router_port)  # the subscription has reached the router
        probe_key = keys.metrics_key("t", 999)
        assert wait_for(lambda: bool(got), poke=lambda: probe.publish(probe_key, b"pp"))
        probe.close()
        agents = [client(router_port) for _ in range(20)]

        def last_words(i: int) -> None:
            agents[i].publish(keys.metrics_key("t", i), bytes([i, i]) + bytes(1000),
                              reliable=True)  # fmt: skip
            agents[i].close()

        threads = [threading.Thread(target=last_words, args=(i,)) for i in range(20)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert wait_for(lambda: {bytes([i, i]) for i in range(20)} <= got)


def test_two_peers_connect_directly_with_scouting_off() -> None:
    port = free_tcp_port()
    listener = ZenohSettings(mode="peer", listen=(loopback_endpoint(port),))
    dialer = ZenohSettings(mode="peer", connect=(loopback_endpoint(port),))
    assert setting(listener.to_config(), "scouting/multicast/enabled") is False
    a, b = ZenohTransport.open(listener.to_config()), ZenohTransport.open(dialer.to_config())
    with a, b:
        got: list[bytes] = []
        a.subscribe("unjam/t/**", lambda k, p: got.append(p))
        assert wait_for(lambda: bool(got), poke=lambda: b.publish("unjam/t/cmd/1", b"hello"))


def test_liveliness_token_disappears_when_its_session_closes(router_port: int) -> None:
    with client(router_port) as watcher:
        seen: list[tuple[str, bool]] = []
        lock = threading.Lock()

        def on_change(key: str, alive: bool) -> None:
            with lock:
                seen.append((key, alive))

        watcher.subscribe_liveliness(keys.all_alive_expr("t"), on_change)
        agent = client(router_port)
        try:
            agent.declare_liveliness(keys.alive_key("t", 5))
            assert wait_for(lambda: ("unjam/t/alive/5", True) in seen)
        finally:
            agent.close()
        assert wait_for(lambda: ("unjam/t/alive/5", False) in seen)
        assert agent.session.is_closed()


def test_queued_subscriptions_deliver_on_poll_in_the_polling_thread(router_port: int) -> None:
    with client(router_port) as agent, client(router_port) as backend:
        got: list[tuple[str, str]] = []
        probe: list[str] = []
        handle = agent.subscribe("unjam/t/mocap/*", lambda k, p: got.append(
            (k, threading.current_thread().name)), queued=True)  # fmt: skip
        agent.subscribe("unjam/t/**", lambda k, p: probe.append(k), queued=True)
        exact: list[tuple[str, bytes]] = []  # a key without wildcards: the key, as given
        agent.subscribe("unjam/t/mocap/3", lambda k, p: exact.append((k, p)), queued=True)
        pose = MocapPose(robot_id=3, stamp_ns=time.time_ns(), seq=1, x=1.0, y=2.0)
        publish = lambda: backend.publish(keys.mocap_key("t", 3), pose.encode())  # noqa: E731
        assert wait_for(lambda: agent.poll() > 0 and bool(got) and bool(exact), poke=publish)
        assert got[0] == ("unjam/t/mocap/3", threading.current_thread().name)
        assert probe[0] == "unjam/t/mocap/3" and exact[0] == ("unjam/t/mocap/3", pose.encode())
        handle.undeclare()
        count, probed = len(got), len(probe)
        assert wait_for(lambda: agent.poll() > 0 and len(probe) > probed, poke=publish)
        assert len(got) == count  # undeclared: the other subscription hears, this one not


def test_keys_received_on_a_wildcard_are_declared_and_still_delivered(router_port: int) -> None:
    with client(router_port) as agent, client(router_port) as robots:
        got: list[tuple[str, bytes]] = []
        agent.subscribe("unjam/t/state/0/0/*", lambda k, p: got.append((k, p)), queued=True,
                        remote=True)  # fmt: skip
        sent = [(keys.state_key("t", (0, 0), rid), bytes([rid])) for rid in (1, 2, 3)]

        def publish() -> None:
            for key, payload in sent:
                robots.publish(key, payload)

        def heard(n: int) -> Callable[[], bool]:
            return lambda: agent.poll() >= 0 and all(got.count(m) >= n for m in sent)

        assert wait_for(heard(1), poke=publish)
        assert all(key in agent.received_keys for key, _ in sent)
        # Once declared, the router sends under the key's id: the same key and payload.
        assert wait_for(heard(5), poke=publish)
        assert {k for k, _ in got} == {k for k, _ in sent}


def test_key_declarations_are_bounded_and_let_only_idle_keys_go(router_port: int) -> None:
    def key(i: int | str) -> str:
        return f"unjam/t/state/0/0/{i}"

    with client(router_port) as agent:
        declared = KeyDeclarations(agent.session, capacity=3)
        declared.refill(100.0)
        for i in range(NEW_KEYS_PER_POLL + 2):  # one poll's budget, then no more
            declared.seen(key(i))
        assert len(declared) == 3
        assert all(key(i) in declared for i in range(3))  # every one in use: none let go
        declared.refill(100.0 + KEY_IDLE_S / 2)
        declared.seen(key(0))  # heard again: in use
        declared.seen(key("new"))
        assert key("new") not in declared  # the others are not idle long enough
        declared.refill(100.0 + KEY_IDLE_S + 0.1)
        declared.seen(key("new"))  # key 1, idle longest, goes
        assert key("new") in declared and key(1) not in declared
        assert key(0) in declared and key(2) in declared
        declared.refill(100.0 + KEY_IDLE_S + 0.2)
        declared.seen(key("newer"))  # then key 2, also idle
        assert key("newer") in declared and key(2) not in declared and key(0) in declared


def test_remote_subscriptions_leave_out_the_sessions_own_puts(router_port: int) -> None:
    with client(router_port) as agent, client(router_port) as other:
        mine: list[str] = []
        everything: list[str] = []
        agent.subscribe("unjam/t/state/**", lambda k, p: mine.append(k), remote=True)
        agent.subscribe("unjam/t/state/**", lambda k, p: everything.append(k))

        def publish() -> None:
            agent.publish("unjam/t/state/own", b"x")
            other.publish("unjam/t/state/other", b"y")

        assert wait_for(lambda: "unjam/t/state/other" in mine
                        and "unjam/t/state/own" in everything, poke=publish)  # fmt: skip
        assert "unjam/t/state/own" not in mine


def test_close_undeclares_everything_and_is_idempotent(router_port: int) -> None:
    t = client(router_port)
    t.subscribe("unjam/t/**", lambda k, p: None)
    t.subscribe_liveliness("unjam/t/alive/*", lambda k, a: None)
    t.declare_liveliness("unjam/t/alive/1")
    t.publish("unjam/t/cmd/1", b"x")
    t.close()
    t.close()
    assert t.session.is_closed()
    t.publish("unjam/t/cmd/1", b"after close")  # does nothing
    with pytest.raises(RuntimeError, match="closed"):
        t.subscribe("unjam/t/**", lambda k, p: None)


def test_lossy_link_over_zenoh_delivers_late_on_its_own_thread(router_port: int) -> None:
    with client(router_port) as sender:
        link = LossyLink(client(router_port), LinkModel(delay_s=0.05, jitter_s=0.01, seed=2))
        try:
            got: list[str] = []
            on_event = lambda k, p: got.append(threading.current_thread().name)  # noqa: E731
            link.subscribe("unjam/t/event/*", on_event)
            assert wait_for(lambda: bool(got), poke=lambda: sender.publish("unjam/t/event/1", b"e"))
            assert set(got) == {"lossy-link"}
        finally:
            link.close()
        assert link.inner.session.is_closed()  # type: ignore[attr-defined]


SUBSCRIBER = textwrap.dedent(
    """
    import sys
    from agent.runtime.shutdown import ShutdownSignal
    from agent.runtime.zenoh_config import ZenohSettings, loopback_endpoint
    from agent.runtime.zenoh_transport import ZenohTransport

    settings = ZenohSettings(mode="peer", listen=(loopback_endpoint(int(sys.argv[1])),))
    with ShutdownSignal() as stop, ZenohTransport.open(settings.to_config()) as transport:
        transport.subscribe("unjam/**", lambda key, payload: None)
        transport.subscribe_liveliness("unjam/*/alive/*", lambda key, alive: None)
        transport.declare_liveliness("unjam/t/alive/0")
        print("ready", flush=True)
        stop.wait()
    print("closed", flush=True)
    """
)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_subscribed_process_exits_within_2s_of_a_signal(sig: signal.Signals) -> None:
    port = free_tcp_port()
    with subprocess.Popen(
        [sys.executable, "-c", SUBSCRIBER, str(port)], cwd=ROOT, stdout=subprocess.PIPE, text=True
    ) as proc:
        try:
            assert proc.stdout is not None
            assert proc.stdout.readline().strip() == "ready"
            proc.send_signal(sig)
            proc.wait(timeout=2.0)  # the hang this guards against never ends
            assert proc.returncode == 0
            assert proc.stdout.read().strip() == "closed"
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_zenoh_args(parser)
    return parser.parse_args(list(argv))


def test_standard_flags_build_the_config() -> None:
    args = parse("--mode", "client", "--connect", "tcp/10.0.0.1:7447", "--connect",
                 "tcp/10.0.0.2:7447", "--cfg", "transport/unicast/max_links:2")  # fmt: skip
    config = zenoh_config_from_args(args)
    assert setting(config, "mode") == "client"
    assert setting(config, "connect/endpoints") == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert setting(config, "transport/unicast/max_links") == 2
    assert setting(config, "scouting/multicast/enabled") is False
    scouting = zenoh_config_from_args(parse("--scout"))
    assert setting(scouting, "scouting/multicast/enabled") is True
    settings = settings_from_args(args)
    assert settings_from_args(parse(*settings.to_args())) == settings


def test_bad_flags_name_the_flag(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--connect"):
        ZenohSettings(connect=("localhost:7447",))
    with pytest.raises(ConfigError, match="--cfg"):
        zenoh_config_from_args(parse("--cfg", "no-colon"))
    with pytest.raises(ConfigError, match="--cfg bogus/key"):
        ZenohSettings(cfg=(("bogus/key", "1"),)).to_config()
    missing = str(tmp_path / "nope.json5")
    with pytest.raises(ConfigError, match=r"nope\.json5: --config"):
        ZenohSettings(config_file=missing).to_config()


def test_config_file_is_applied_then_flags_win(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(json.dumps({"mode": "client", "connect": {"endpoints": ["tcp/1.2.3.4:7447"]}}))
    config = zenoh_config_from_args(parse("--config", str(path), "--mode", "peer"))
    assert setting(config, "mode") == "peer"
    assert setting(config, "connect/endpoints") == ["tcp/1.2.3.4:7447"]


def test_shared_memory_is_off_unless_a_config_file_or_cfg_says_otherwise(
    tmp_path: Path,
) -> None:
    assert setting(zenoh_config_from_args(parse()), SHM_KEY) is False
    assert setting(zenoh_config_from_args(parse("--cfg", f"{SHM_KEY}:true")), SHM_KEY) is True
    path = tmp_path / "zenoh.json5"
    path.write_text(json.dumps({"transport": {"shared_memory": {"enabled": True}}}))
    assert setting(zenoh_config_from_args(parse("--config", str(path))), SHM_KEY) is True


def test_a_fleet_command_started_on_its_own_runs_zenoh_on_one_thread(router_port: int) -> None:
    """``unjam sim-backend`` (like ``agent`` and ``record``) started without
    ``$ZENOH_RUNTIME`` takes the fleet's one-thread runtime, as in ``unjam run``: no
    link threads of Zenoh's default runtime (``rx-*``, ``tx-*``, ``net-*``)."""
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    argv = [sys.executable, "-m", "sim_backend.fleet.cli", "sim-backend", "--scenario", "swap3",
            "--mode", "client", "--connect", loopback_endpoint(router_port)]  # fmt: skip
    with client(router_port) as watcher:
        poses: list[bytes] = []
        watcher.subscribe(keys.mocap_key(keys.DEFAULT_FLEET, 0), lambda k, p: poses.append(p))
        backend = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL)  # fmt: skip
        try:
            assert wait_for(lambda: bool(poses), timeout_s=60)  # its session is up and linked
            task = Path(f"/proc/{backend.pid}/task")
            names = [(t / "comm").read_text().strip() for t in task.iterdir()]
        finally:
            stop_process(backend)
    assert "app-0" in names
    assert not [n for n in names if n.startswith(("rx-", "tx-", "net-", "acc-"))], names


def test_open_session_waits_for_a_router_that_starts_late() -> None:
    port = free_tcp_port()
    config = ZenohSettings.client_of(loopback_endpoint(port)).to_config()
    with pytest.raises(zenoh.ZError):
        open_session(config)
    router = open_router(port)
    try:
        session = open_session(config, timeout_s=20)
        session.close()
    finally:
        router.close()


STUCK_NODE = textwrap.dedent(
    """
    import sys, threading
    from agent.runtime.process_support import serve
    from agent.runtime.zenoh_config import ZenohSettings, loopback_endpoint

    class Stuck:
        def start(self):
            print("ready", file=sys.stderr, flush=True)  # stdout goes nowhere

        def run(self, stop):
            stuck_in_native_code(threading.Lock())

        def stop(self):
            pass

    def stuck_in_native_code(lock):
        lock.acquire()
        lock.acquire()  # SIGTERM's handler runs and this acquire goes on: stuck for good

    settings = ZenohSettings(mode="peer", listen=(loopback_endpoint(int(sys.argv[1])),))
    serve(settings, lambda transport: Stuck())
    """
)


def test_a_child_stuck_after_sigterm_leaves_its_stacks_in_its_log(tmp_path: Path) -> None:
    """``unjam run`` sends a child that did not leave in time STACKS_SIGNAL, then SIGKILL:
    its log says where it was stuck, even in native code where no Python handler runs."""
    from sim_backend.fleet.orchestrator import _Child

    child = _Child("stuck", [sys.executable, "-c", STUCK_NODE, str(free_tcp_port())], tmp_path)
    try:
        log_file = tmp_path / "stuck.log"
        deadline = time.monotonic() + 60
        while child.alive() and time.monotonic() < deadline:  # until serve() has started
            if "ready" in log_file.read_text():
                break
            time.sleep(0.05)
        child.terminate()
        code = child.wait_or_kill(time.monotonic() + 0.5)
        assert code == -signal.SIGKILL and child.killed
        text = log_file.read_text()
        assert "Current thread 0x" in text and "in stuck_in_native_code" in text, text[-2000:]
    finally:
        if child.alive():
            child.proc.kill()
            child.proc.wait(timeout=30)


SIGNAL_INSIDE_WAIT = textwrap.dedent(
    """
    import signal
    from agent.runtime.shutdown import ShutdownSignal

    with ShutdownSignal() as stop:
        # The signal comes while this thread holds the event's internal lock, as inside
        # stop.wait() between its lock's acquire and release.
        with stop.event._cond:
            signal.raise_signal(signal.SIGTERM)  # its handler runs here
        print("set" if stop.event.wait(20) else "not set", flush=True)
    """
)


def test_a_signal_inside_the_events_wait_still_stops_the_process() -> None:
    """The race behind an agent that ignored SIGTERM: a handler calling ``event.set()``
    there waits for its own thread's lock forever."""
    proc = subprocess.run([sys.executable, "-c", SIGNAL_INSIDE_WAIT], cwd=ROOT, text=True,
                          capture_output=True, timeout=60)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "set"


def test_shutdown_signal_sets_the_event_then_interrupts() -> None:
    previous = signal.getsignal(signal.SIGTERM)
    with ShutdownSignal() as stop:
        assert not stop.requested
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(20)
        assert stop.received == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGTERM)
    assert signal.getsignal(signal.SIGTERM) == previous
