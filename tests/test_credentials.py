"""The credentials of ``unjam run``'s embedded router: files made for a run (0600, in a
0700 directory, gone when it ends), read back or refused naming the file, and a process
started by hand against a router that authenticates, which fails in one line without
them and runs with them. Sessions are real, on a router in this process on loopback;
processes are real ``python -m agent.cli`` children."""

from __future__ import annotations

import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.errors import ConfigError
from agent.runtime.credentials import Credentials, RunCredentials, read_credentials
from agent.runtime.process_support import stop_process
from agent.runtime.security import open_authenticated_router
from agent.runtime.zenoh_config import free_tcp_port, loopback_endpoint

ROOT = Path(__file__).resolve().parents[1]
FLEET = "lab"
DEADLINE_S = 60.0


def test_a_runs_credentials_are_private_and_go_away(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with RunCredentials(FLEET, ["backend", "robot-3"]) as made:
        assert made.directory.parent == tmp_path
        assert stat.S_IMODE(made.directory.stat().st_mode) == 0o700
        names = {p.name for p in made.directory.iterdir()}
        assert names == {"backend", "robot-3", "dictionary.txt"}
        for path in made.directory.iterdir():
            assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
        robot = read_credentials(made.file("robot-3"))
        assert robot.user == "robot-3.lab" and len(robot.password) >= 32
        assert robot.password not in repr(robot)
        lines = made.dictionary.read_text().split()
        assert lines == [read_credentials(made.file(w)).line() for w in ("backend", "robot-3")]
        with pytest.raises(ConfigError, match="no credentials for 'robot-4'"):
            made.file("robot-4")
        again = RunCredentials(FLEET, ["robot-3"])
        assert read_credentials(again.file("robot-3")).password != robot.password
        again.remove()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("content", [b"", b"robot-3.lab\n", b":secret\n", b"robot-3.lab:\n",
                                     b"a:b\nc:d\n", b"\xff\xfe:\x00", b"robot 3:pw\n",
                                     b"r:" + b"x" * 5000])  # fmt: skip
def test_a_bad_credentials_file_is_refused_naming_it(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "robot-3"
    path.write_bytes(content)
    with pytest.raises(ConfigError) as info:
        read_credentials(path)
    assert info.value.path == str(path) and info.value.field == "--credentials"
    with pytest.raises(ConfigError, match="cannot read it"):
        read_credentials(tmp_path / "missing")


def test_a_credentials_line_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "c"
    path.write_text("  backend.lab:abc:def  \n\n")
    assert read_credentials(path) == Credentials("backend.lab", "abc:def")


@pytest.fixture(scope="module")
def router() -> Iterator[tuple[str, RunCredentials]]:
    """An authenticating router in this process (as ``unjam run``'s), and its credentials."""
    with RunCredentials(FLEET, ["recorder", "robot-0"]) as made:
        port = free_tcp_port()
        session = open_authenticated_router(port, made, [0])
        yield loopback_endpoint(port), made
        session.close()  # type: ignore[no-untyped-call]


def _record(endpoint: str, tmp: Path, *extra: str, wait: bool = True) -> tuple[int, str]:
    """``unjam record`` by hand on ``endpoint``: its exit status and stderr, once it has
    exited by itself (``wait``) or once its log exists and it was stopped."""
    out, err = tmp / "log.mcap", tmp / "record.err"
    with open(err, "wb") as stderr:
        proc = subprocess.Popen([sys.executable, "-m", "agent.cli", "record", "--out", str(out),
                                 "--fleet", FLEET, "--mode", "client", "--connect", endpoint,
                                 *extra], cwd=ROOT, stdout=subprocess.DEVNULL,
                                stderr=stderr)  # fmt: skip
        try:
            end = time.monotonic() + DEADLINE_S
            while proc.poll() is None and (wait or not out.exists()) and time.monotonic() < end:
                time.sleep(0.05)
            assert wait or proc.poll() is None, err.read_text()
        finally:
            code = stop_process(proc)
    return code, err.read_text()


def test_a_process_without_credentials_fails_in_one_line(
    router: tuple[str, RunCredentials], tmp_path: Path
) -> None:
    endpoint, _ = router
    code, err = _record(endpoint, tmp_path)
    assert code == 2, err
    (line,) = err.strip().splitlines()
    assert "--credentials" in line and endpoint in line and "refused" in line


def test_a_process_with_wrong_credentials_says_so(
    router: tuple[str, RunCredentials], tmp_path: Path
) -> None:
    endpoint, _ = router
    wrong = tmp_path / "recorder"
    wrong.write_text("recorder.lab:" + "0" * 48)
    code, err = _record(endpoint, tmp_path, "--credentials", str(wrong))
    assert code == 2, err
    (line,) = err.strip().splitlines()
    assert "are not the router's" in line


def test_a_process_with_its_credentials_joins(
    router: tuple[str, RunCredentials], tmp_path: Path
) -> None:
    """The recorder with its file runs until stopped and leaves a readable log."""
    from agent.wire.mcap_log import read_log

    endpoint, made = router
    code, err = _record(endpoint, tmp_path, "--credentials", str(made.file("recorder")),
                        wait=False)  # fmt: skip
    assert code == 0, err
    read_log(tmp_path / "log.mcap")
