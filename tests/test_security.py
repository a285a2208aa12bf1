"""Secure mode for real: the fleet's certificates, an ``unjam router --secure`` process on
a loopback TLS port, and Zenoh sessions of this process holding the certificates of
robots, the backend, the recorder, the operator and the viewer. The same access control
by user name, on a router with the credentials ``unjam run`` makes for its processes
(Zenoh's user-password authentication, :mod:`agent.runtime.credentials`), takes the same
tests (the ``sessions`` fixture opens both).

What must not arrive is checked against what must: each test keeps publishing both
until the allowed messages have arrived several times, so a forbidden message had every
chance to arrive too (and a router without access control fails the test).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from agent.errors import ConfigError
from agent.runtime import certs
from agent.runtime.credentials import RunCredentials
from agent.runtime.process_support import stop_process
from agent.runtime.security import (
    access_control,
    open_authenticated_router,
    router_config,
    secure_settings,
    with_credentials,
)
from agent.runtime.zenoh_config import (
    ZenohSettings,
    free_tcp_port,
    loopback_endpoint,
    open_session,
)
from agent.runtime.zenoh_transport import ZenohTransport
from agent.wire import keys

ROOT = Path(__file__).resolve().parents[1]
FLEET = "lab"
DEADLINE_S = 60.0
"""Generous: a router's start-up and TLS handshakes on a loaded 2-core machine."""
ENOUGH = 5
"""Allowed messages that must arrive before the forbidden ones are judged absent."""


def _unjam(*argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "agent.cli", *argv], capture_output=True,
                          text=True, timeout=timeout_s, cwd=ROOT)  # fmt: skip


@pytest.fixture(scope="module")
def fleet_certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("certs") / "lab"
    certs.init_fleet(directory, FLEET, 6)
    return directory


@pytest.fixture(scope="module")
def foreign_certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Another CA's fleet of the same name: its robot-3 is not the lab's."""
    directory = tmp_path_factory.mktemp("certs") / "other"
    certs.init_fleet(directory, FLEET, 6)
    return directory


# -- certificates ---------------------------------------------------------------------------


def test_init_writes_the_named_files_keys_0600_and_overwrites_nothing(tmp_path: Path) -> None:
    directory = tmp_path / "c"
    proc = _unjam("certs", "init", str(directory), "--fleet", "site", "--robots", "3")
    assert proc.returncode == 0, proc.stderr
    everyone = ("router", "backend", "recorder", "operator", "viewer", "robot-0", "robot-1",
                "robot-2")  # fmt: skip
    names = {"ca.pem", "ca.key"} | {f"{w}.{e}" for w in everyone for e in ("pem", "key")}
    assert {p.name for p in directory.iterdir()} == names
    for path in directory.glob("*.key"):
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    for who in ("router", "backend", "recorder", "operator", "viewer", "robot-2"):
        identity = certs.load_identity(directory, who, "site")
        assert identity.common_name == f"{who}.site"
    before = (directory / "robot-1.pem").read_bytes()
    again = _unjam("certs", "init", str(directory), "--fleet", "site", "--robots", "3")
    assert again.returncode == 2 and "--force" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1
    assert (directory / "robot-1.pem").read_bytes() == before
    forced = _unjam("certs", "init", str(directory), "--fleet", "site", "--robots", "3",
                    "--force")  # fmt: skip
    assert forced.returncode == 0, forced.stderr
    assert (directory / "robot-1.pem").read_bytes() != before
    assert stat.S_IMODE((directory / "robot-1.key").stat().st_mode) == 0o600


def test_add_issues_a_robot_or_a_role_from_the_fleet_ca(tmp_path: Path) -> None:
    directory = tmp_path / "c"
    certs.init_fleet(directory, "site", 1)
    proc = _unjam("certs", "add", str(directory), "--robot", "7")
    assert proc.returncode == 0, proc.stderr
    assert certs.load_identity(directory, "robot-7", "site").common_name == "robot-7.site"
    assert certs.fleet_robots(directory) == [0, 7]
    again = _unjam("certs", "add", str(directory), "--robot", "7")
    assert again.returncode == 2 and "exists" in again.stderr
    role = _unjam("certs", "add", str(directory), "--role", "router", "--host", "10.0.0.5",
                  "--force")  # fmt: skip
    assert role.returncode == 0, role.stderr
    router = x509.load_pem_x509_certificate((directory / "router.pem").read_bytes())
    names = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "10.0.0.5" in {str(ip) for ip in names.get_values_for_type(x509.IPAddress)}
    assert "localhost" in names.get_values_for_type(x509.DNSName)


def _reissue(directory: Path, who: str, *, cn: str | None = None, days: float = 30,
             start_days: float = 0) -> None:
    """Replace ``who``'s certificate by one the fleet CA signs with another common name
    or validity (as an attacker or a neglected robot might hold)."""
    ca = x509.load_pem_x509_certificate((directory / "ca.pem").read_bytes())
    ca_key = serialization.load_pem_private_key((directory / "ca.key").read_bytes(), None)
    assert isinstance(ca_key, ec.EllipticCurvePrivateKey)
    key = serialization.load_pem_private_key((directory / f"{who}.key").read_bytes(), None)
    assert isinstance(key, ec.EllipticCurvePrivateKey)
    start = dt.datetime.now(dt.UTC) + dt.timedelta(days=start_days)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn or f"{who}.lab")])
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(ca.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(start + dt.timedelta(days=days))
            .sign(ca_key, hashes.SHA256()))  # fmt: skip
    (directory / f"{who}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))


@pytest.mark.parametrize("case, words", [
    ("missing", "no such certificate"),
    ("expired", "expired on"),
    ("not yet valid", "not valid before"),
    ("foreign", "not issued by the fleet's CA"),
    ("other fleet", "for fleet 'elsewhere', not 'lab'"),
    ("other robot", "is not robot-3.<fleet>"),
    ("other key", "does not belong to robot-3.pem"),
])  # fmt: skip
def test_a_process_refuses_a_bad_certificate_in_one_line(
    tmp_path: Path, foreign_certs: Path, case: str, words: str
) -> None:
    directory = tmp_path / "c"
    certs.init_fleet(directory, FLEET, 5)
    if case == "missing":
        (directory / "robot-3.pem").unlink()
    elif case == "expired":
        _reissue(directory, "robot-3", start_days=-10, days=5)
    elif case == "not yet valid":
        _reissue(directory, "robot-3", start_days=3)
    elif case == "foreign":
        (directory / "robot-3.pem").write_bytes((foreign_certs / "robot-3.pem").read_bytes())
    elif case == "other fleet":
        _reissue(directory, "robot-3", cn="robot-3.elsewhere")
    elif case == "other robot":
        _reissue(directory, "robot-3", cn="robot-4.lab")
    else:
        (directory / "robot-3.key").write_bytes((directory / "robot-4.key").read_bytes())
    with pytest.raises(ConfigError, match=words):
        certs.load_identity(directory, "robot-3", FLEET)
    if case not in ("expired", "foreign"):
        return  # the process's own line is the same error's: two of them are enough
    proc = subprocess.run([sys.executable, "-m", "agent.runtime.cli", "agent", "--id", "3",
                           "--scenario", "swap3", "--fleet", FLEET, "--secure", str(directory),
                           "--mode", "client", "--connect", "tls/127.0.0.1:9"],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "--secure" in lines[0], proc.stderr


def test_secure_mode_takes_tls_endpoints_only(fleet_certs: Path) -> None:
    plain = ZenohSettings.client_of("tcp/127.0.0.1:7447")
    with pytest.raises(ConfigError, match="tls/HOST:PORT"):
        secure_settings(plain, fleet_certs, "robot-3", FLEET)


# -- the router's access control ------------------------------------------------------------


def test_access_control_is_default_deny_with_one_subject_per_common_name() -> None:
    acl = access_control(FLEET, [3, 4])
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects == {"router": ["router.lab"], "backend": ["backend.lab"],
                        "recorder": ["recorder.lab"], "operator": ["operator.lab"],
                        "viewer": ["viewer.lab"], "robot-3": ["robot-3.lab"],
                        "robot-4": ["robot-4.lab"]}  # fmt: skip
    by_user = access_control(FLEET, [3, 4], by="usernames")
    assert {s["id"]: s["usernames"] for s in by_user["subjects"]} == subjects
    assert (by_user["rules"], by_user["policies"]) == (acl["rules"], acl["policies"])
    rules = {r["id"]: r for r in acl["rules"]}
    policy = {p["subjects"][0]: p["rules"] for p in acl["policies"]}

    def granted(who: str, flow: str, message: str) -> set[str]:
        return {e for rid in policy[who] for e in rules[rid]["key_exprs"]
                if flow in rules[rid]["flows"] and message in rules[rid]["messages"]}

    assert granted("robot-3", "ingress", "put") == {
        "unjam/lab/state/*/*/3", "unjam/lab/cmd/3", "unjam/lab/event/3", "unjam/lab/metrics/3"}
    assert granted("recorder", "ingress", "put") == set()
    assert granted("viewer", "ingress", "put") == {"unjam/lab/event/fleet"}
    assert granted("viewer", "ingress", "declare_subscriber") == {"unjam/lab/**"}
    assert granted("recorder", "ingress", "declare_subscriber") == {"unjam/lab/**"}
    assert granted("backend", "ingress", "declare_subscriber") == {
        "unjam/lab/cmd/*", "unjam/lab/state/*/*/*", "unjam/lab/hold/*"}
    assert granted("operator", "ingress", "put") == {"unjam/lab/run", "unjam/lab/event/fleet",
                                                     "unjam/lab/hold/*"}  # fmt: skip
    assert "unjam/lab/hold/*" not in granted("robot-3", "ingress", "put")
    assert {"unjam/lab/hold/3", "unjam/lab/hold/fleet"} <= granted("robot-3", "ingress",
                                                                   "declare_subscriber")


def test_router_config_is_the_routers_json(fleet_certs: Path, tmp_path: Path) -> None:
    out = tmp_path / "zenohd.json5"
    proc = _unjam("certs", "router-config", str(fleet_certs), "--listen", "tls/0.0.0.0:7447",
                  "--out", str(out))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    config = json.loads(out.read_text())
    settings = ZenohSettings(mode="router", listen=("tls/0.0.0.0:7447",))
    assert config == router_config(settings, fleet_certs)
    assert config["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    tls = config["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True and tls["root_ca_certificate"].endswith("ca.pem")
    assert {s["id"] for s in config["access_control"]["subjects"]} >= {
        f"robot-{i}" for i in range(6)}
    zenoh.Config.from_json5(out.read_text())  # Zenoh takes it
    tcp = _unjam("certs", "router-config", str(fleet_certs), "--listen", "tcp/0.0.0.0:7447")
    assert tcp.returncode == 2 and "tls/HOST:PORT" in tcp.stderr


@pytest.fixture(scope="module")
def secure_router(fleet_certs: Path) -> Iterator[str]:
    """The endpoint of an ``unjam router --secure`` process on a free loopback port."""
    for _ in range(5):
        port = free_tcp_port()
        endpoint = f"tls/127.0.0.1:{port}"
        router = subprocess.Popen([sys.executable, "-m", "agent.cli", "router", "--secure",
                                   str(fleet_certs), "--listen", endpoint], cwd=ROOT,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
        try:
            session = None
            end = time.monotonic() + DEADLINE_S
            while router.poll() is None and session is None and time.monotonic() < end:
                try:
                    session = _session(endpoint, fleet_certs, "operator", timeout_s=1.0)
                except zenoh.ZError:
                    continue
            if session is not None:
                session.close()  # type: ignore[no-untyped-call]
                yield endpoint
                return
        finally:
            stop_process(router)
            assert router.stderr is not None
            router.stderr.close()
    pytest.fail("no secure router could listen on a free port in five tries")


def _session(endpoint: str, directory: Path, who: str, *,
             timeout_s: float = DEADLINE_S) -> zenoh.Session:  # fmt: skip
    settings = secure_settings(ZenohSettings.client_of(endpoint), directory, who, FLEET)
    return open_session(settings.to_config(), timeout_s=timeout_s)


class Ear:
    """A session's subscriptions, counting what arrives per key."""

    def __init__(self, transport: ZenohTransport, *exprs: str) -> None:
        self.lock = threading.Lock()
        self.got: dict[str, int] = {}
        for expr in exprs:
            transport.subscribe(expr, self._on_sample)

    def _on_sample(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.got[key] = self.got.get(key, 0) + 1

    def count(self, key: str) -> int:
        with self.lock:
            return self.got.get(key, 0)

    def keys(self) -> set[str]:
        with self.lock:
            return set(self.got)


@pytest.fixture(scope="module")
def run_credentials() -> Iterator[RunCredentials]:
    with RunCredentials(FLEET, [*certs.ROLES, *(f"robot-{i}" for i in range(6))]) as made:
        yield made


@pytest.fixture(scope="module")
def authenticated_router(run_credentials: RunCredentials) -> Iterator[str]:
    """The endpoint of a router in this process that admits the users of
    ``run_credentials`` only, as ``unjam run``'s embedded router does."""
    port = free_tcp_port()
    router = open_authenticated_router(port, run_credentials, range(6))
    yield loopback_endpoint(port)
    router.close()  # type: ignore[no-untyped-call]


def _user_session(endpoint: str, credentials: Path | None) -> zenoh.Session:
    settings = with_credentials(ZenohSettings.client_of(endpoint), credentials)
    return zenoh.open(settings.to_config())


@pytest.fixture(params=["certificates", "credentials"])
def sessions(request: pytest.FixtureRequest) -> Iterator[Callable[[str], ZenohTransport]]:
    """Opens transports as ``who`` of the secure router (by certificate) or of the
    authenticated one (by user name and password); closes them after the test."""
    opened: list[ZenohTransport] = []
    if request.param == "certificates":
        endpoint, directory = request.getfixturevalue("secure_router"), \
            request.getfixturevalue("fleet_certs")  # fmt: skip
    else:
        endpoint = request.getfixturevalue("authenticated_router")
        made = request.getfixturevalue("run_credentials")

    def open_as(who: str) -> ZenohTransport:
        if request.param == "certificates":
            session = _session(endpoint, directory, who)
        else:
            session = _user_session(endpoint, made.file(who))
        transport = ZenohTransport(session)
        opened.append(transport)
        return transport

    yield open_as
    for transport in reversed(opened):
        transport.close()


def _until(condition: Callable[[], bool], poke: Callable[[], None]) -> bool:
    end = time.monotonic() + DEADLINE_S
    while time.monotonic() < end:
        poke()
        if condition():
            return True
        time.sleep(0.05)
    return condition()


def _state(robot_id: int) -> bytes:
    """Payloads do not matter to the router: its access control goes by key."""
    return f"state of robot {robot_id}".encode()


def _cmd(robot_id: int) -> bytes:
    return f"command for robot {robot_id}".encode()


def test_a_client_without_a_certificate_or_of_another_ca_cannot_connect(
    secure_router: str, fleet_certs: Path, foreign_certs: Path
) -> None:
    with pytest.raises(zenoh.ZError):
        _session(secure_router, foreign_certs, "robot-3", timeout_s=0.0)
    no_cert = ZenohSettings(mode="client", connect=(secure_router,), cfg=(
        ("transport/link/tls/root_ca_certificate", json.dumps(str(fleet_certs / "ca.pem"))),))
    with pytest.raises(zenoh.ZError):
        zenoh.open(no_cert.to_config())
    plain = ZenohSettings.client_of(secure_router.replace("tls/", "tcp/", 1))
    with pytest.raises(zenoh.ZError):
        zenoh.open(plain.to_config())
    _session(secure_router, fleet_certs, "robot-3", timeout_s=0.0).close()  # type: ignore[no-untyped-call]


def test_a_stranger_or_a_wrong_password_cannot_connect(
    authenticated_router: str, run_credentials: RunCredentials, tmp_path: Path
) -> None:
    with pytest.raises(zenoh.ZError):
        _user_session(authenticated_router, None)
    wrong = tmp_path / "robot-3"
    wrong.write_text("robot-3.lab:" + "0" * 48 + "\n")
    with pytest.raises(zenoh.ZError):
        _user_session(authenticated_router, wrong)
    other_fleet = tmp_path / "robot-3-of-another-fleet"
    password = run_credentials.file("robot-3").read_text().split(":")[1]
    other_fleet.write_text(f"robot-3.site:{password}")
    with pytest.raises(zenoh.ZError):
        _user_session(authenticated_router, other_fleet)
    _user_session(authenticated_router, run_credentials.file("robot-3")).close()  # type: ignore[no-untyped-call]


def test_robot_3_cannot_command_move_or_speak_for_robot_4(
    sessions: Callable[[str], ZenohTransport]
) -> None:
    backend = Ear(sessions("backend"), keys.all_cmds_expr(FLEET), keys.all_states_expr(FLEET),
                  keys.all_holds_expr(FLEET))  # fmt: skip
    robot5 = Ear(sessions("robot-5"), keys.all_states_expr(FLEET), keys.all_mocap_expr(FLEET),
                 keys.cell_states_expr(FLEET, (0, 0)))  # fmt: skip
    robot3 = sessions("robot-3")
    forbidden = {keys.cmd_key(FLEET, 4): _cmd(4), keys.mocap_key(FLEET, 4): b"pose",
                 keys.mocap_key(FLEET, 3): b"pose", keys.state_key(FLEET, (0, 0), 4): _state(4),
                 keys.cmd_key(FLEET, 5): _cmd(5), keys.hold_key(FLEET, None): b"stop",
                 keys.hold_key(FLEET, 4): b"stop"}  # fmt: skip
    own_cmd, own_state = keys.cmd_key(FLEET, 3), keys.state_key(FLEET, (0, 0), 3)

    def poke() -> None:
        for key, payload in forbidden.items():
            robot3.publish(key, payload)
        robot3.publish(own_cmd, _cmd(3))
        robot3.publish(own_state, _state(3))

    assert _until(lambda: backend.count(own_cmd) >= ENOUGH and robot5.count(own_state) >= ENOUGH,
                  poke)  # fmt: skip
    assert backend.keys() == {own_cmd, own_state}
    assert robot5.keys() == {own_state}


def test_subscribing_to_another_robots_commands_gets_nothing(
    sessions: Callable[[str], ZenohTransport]
) -> None:
    robot3 = Ear(sessions("robot-3"), keys.cmd_key(FLEET, 4), keys.all_cmds_expr(FLEET),
                 keys.fleet_expr(FLEET), keys.cell_states_expr(FLEET, (0, 0)))  # fmt: skip
    backend = Ear(sessions("backend"), keys.all_cmds_expr(FLEET))
    robot4 = sessions("robot-4")
    cmd, state = keys.cmd_key(FLEET, 4), keys.state_key(FLEET, (0, 0), 4)

    def poke() -> None:
        robot4.publish(cmd, _cmd(4))
        robot4.publish(state, _state(4))

    assert _until(lambda: backend.count(cmd) >= ENOUGH and robot3.count(state) >= ENOUGH, poke)
    assert robot3.keys() == {state}


def test_the_recorders_certificate_cannot_publish(
    sessions: Callable[[str], ZenohTransport]
) -> None:
    operator = Ear(sessions("operator"), keys.fleet_expr(FLEET))
    recorder = sessions("recorder")
    backend = sessions("backend")
    said = [keys.event_key(FLEET, None), keys.run_key(FLEET), keys.cmd_key(FLEET, 1),
            keys.state_key(FLEET, (0, 0), 1), keys.mocap_key(FLEET, 1),
            keys.metrics_key(FLEET, 1)]  # fmt: skip
    control = keys.mocap_key(FLEET, 2)

    def poke() -> None:
        for key in said:
            recorder.publish(key, b"x")
            recorder.publish(key, b"x", reliable=True)
        backend.publish(control, b"pose")

    assert _until(lambda: operator.count(control) >= ENOUGH, poke)
    assert operator.keys() == {control}


def test_the_viewer_may_only_say_it_is_ready(
    sessions: Callable[[str], ZenohTransport]
) -> None:
    """``unjam view`` announces itself on the fleet-wide event key, and nowhere else."""
    operator = Ear(sessions("operator"), keys.fleet_expr(FLEET))
    viewer = sessions("viewer")
    ready = keys.event_key(FLEET, None)
    said = [keys.run_key(FLEET), keys.cmd_key(FLEET, 1), keys.state_key(FLEET, (0, 0), 1),
            keys.mocap_key(FLEET, 1), keys.event_key(FLEET, 1), keys.hold_key(FLEET, None)]

    def poke() -> None:
        for key in said:
            viewer.publish(key, b"x")
        viewer.publish(ready, b"ready", reliable=True)

    assert _until(lambda: operator.count(ready) >= ENOUGH, poke)
    assert operator.keys() == {ready}


@pytest.mark.slow
def test_circle20_runs_in_secure_mode_as_the_plain_run_does(tmp_path: Path) -> None:
    """As ``test_runtime_run.test_circle20_with_shaping_is_safe_and_completes``, secure."""
    proc = _unjam("run", "circle20", "--secure", "--duration", "300", "--out", str(tmp_path),
                  "--json", "--quiet", timeout_s=420)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout)
    assert result["clean"] is True and result["collisions"] == 0
    assert result["success"] is True, f"{result['robots_at_goal']}/20 at goal"


def test_swap3_runs_in_secure_mode_with_fresh_certificates(tmp_path: Path) -> None:
    """With the live view too, which joins with the viewer's certificate."""
    proc = _unjam("run", "swap3", "--secure", "--live", "127.0.0.1:0", "--out", str(tmp_path),
                  "--json", "--quiet", timeout_s=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout)
    assert result["success"] is True and result["clean"] is True
    assert result["collisions"] == 0
    (made,) = tmp_path.glob("*-logs/certs")
    assert certs.fleet_robots(made) == [0, 1, 2]
    assert stat.S_IMODE((made / "robot-0.key").stat().st_mode) == 0o600
    assert os.path.exists(result["mcap"])
