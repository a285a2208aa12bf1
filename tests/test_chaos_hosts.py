"""``unjam chaos`` on real test hosts: network namespaces, nftables, Toxiproxy, real
processes and the recorder's MCAP log. Needs root (CI runs the suite as root)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from agent.cli import main
from agent.wire.mcap_log import read_log
from agent.wire.messages import EventKind
from sim_backend.chaos import netns
from sim_backend.chaos.faults import faketime_env, write_offset
from sim_backend.chaos.plan import load_plan
from sim_backend.chaos.runner import ChaosOptions, run_plan
from sim_backend.chaos.toxiproxy import server_binary

ROOT = Path(__file__).resolve().parents[1]
ROOT_ONLY = pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces and nftables "
                               "need root (CI runs the suite as root)")  # fmt: skip
DEADLINE_S = 120.0


@pytest.fixture(scope="session")
def host_tools(ensure_command: Callable[[str, str], str]) -> None:
    """``ip`` and ``nft``, installed from Debian when missing."""
    ensure_command("ip", "iproute2")
    ensure_command("nft", "nftables")


@pytest.fixture(scope="session")
def toxiproxy() -> Path:
    """Toxiproxy's server, built once from its pinned Go module into the cache."""
    return server_binary()


def _poll(condition: Callable[[], bool], what: str, deadline_s: float = DEADLINE_S) -> None:
    end = time.monotonic() + deadline_s
    while not condition():
        if time.monotonic() > end:
            pytest.fail(f"not within {deadline_s:g} s: {what}")
        time.sleep(0.05)


@pytest.fixture
def leave_nothing() -> Iterator[list[str]]:
    """Tags of runs a test starts; whatever of them is left afterwards is removed."""
    tags: list[str] = []
    yield tags
    for tag in tags:
        netns.reap(tag)


PLAN = """
scenario = "circle20"
robots = 3
duration_s = 120
[topology]
hosts = 2
routers = "mesh"
[[faults]]
kind = "latency"
target = "host:1"
delay_ms = 50.0
jitter_ms = 10.0
start_s = 0.5
end_s = 6.0
[[faults]]
kind = "partition"
target = "host:2"
start_s = 1.0
end_s = 4.0
[[faults]]
kind = "pause"
target = "robot:0"
start_s = 2.0
end_s = 5.0
"""


@ROOT_ONLY
def test_two_hosts_with_a_partition_a_sigstop_and_a_delay_arrive_without_collision(
        tmp_path: Path, host_tools: None, toxiproxy: Path, leave_nothing: list[str]) -> None:
    path = tmp_path / "three.toml"
    path.write_text(PLAN, encoding="utf-8")
    plan = load_plan(path)
    assert plan.topology.placement([0, 1, 2]) == {0: 1, 1: 1, 2: 2}
    tag = f"{netns.NS_PREFIX}{os.getpid()}-test3"
    leave_nothing.append(tag)
    cell = run_plan(plan, ChaosOptions(out_dir=tmp_path / "runs", tag=tag))
    assert cell.reason == "completed", cell
    assert (cell.collisions, cell.robots_at_goal, cell.robots_removed) == (0, 3, 0)
    assert (cell.leftover_processes, cell.leftover_namespaces) == (0, 0)
    assert cell.messages_received is not None and cell.messages_received > 0
    assert cell.messages_logged == cell.messages_received
    assert cell.recovery_s is not None and cell.min_robot_gap_m is not None
    events = read_log(cell.mcap).events()
    started = {int(e.value) for _, e in events if e.kind == EventKind.FAULT_STARTED}
    ended = {int(e.value) for _, e in events if e.kind == EventKind.FAULT_ENDED}
    assert started == ended == {0, 1, 2}
    # the faults did cut: the backend's watchdog stopped the paused robot (0) and the
    # one cut off (2, alone on host 2), within their windows
    stopped = {e.robot_id for _, e in events if e.kind == EventKind.WATCHDOG_STOP}
    assert {0, 2} <= stopped
    assert netns.leftover_namespaces(tag) == netns.leftover_processes(tag) == 0


@ROOT_ONLY
def test_sigkill_of_unjam_chaos_leaves_no_process_and_no_namespace(
        tmp_path: Path, host_tools: None, leave_nothing: list[str]) -> None:
    path = tmp_path / "idle.toml"
    path.write_text('scenario = "circle20"\nrobots = 2\nduration_s = 600\n'
                    '[topology]\nhosts = 2\n', encoding="utf-8")  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-m", "agent.cli", "chaos", str(path), "--out",
                             str(tmp_path / "runs")], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)  # fmt: skip
    tag = f"{netns.NS_PREFIX}{proc.pid}-1"
    leave_nothing.append(tag)
    try:
        # hub router, recorder, backend, two host routers and two agents
        _poll(lambda: len(netns.processes_of(tag)) >= 7 or proc.poll() is not None,
              "the run's processes are up")
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert netns.leftover_namespaces(tag) == 3
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        if proc.stderr is not None:
            proc.stderr.close()
    _poll(lambda: netns.leftover_processes(tag) == 0 and netns.leftover_namespaces(tag) == 0,
          "the reaper removed every process and namespace of the run")


def test_without_root_unjam_chaos_says_so_in_one_line(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    assert main(["chaos", "partition-host"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs root" in err, err
    assert not netns.namespaces(f"{netns.NS_PREFIX}{os.getpid()}-")


def test_a_clock_fault_shifts_the_wall_clock_of_a_process_and_shifts_it_back(
        tmp_path: Path, ensure_command: Callable[[str, str], str]) -> None:
    ensure_command("faketime", "faketime")
    offset_file = tmp_path / "offset.txt"
    write_offset(offset_file, 250.0)
    tick = "import time\nwhile True:\n print(time.time_ns())\n time.sleep(0.05)"
    child = subprocess.Popen([sys.executable, "-u", "-c", tick],
                             stdout=subprocess.PIPE, text=True,
                             env=dict(os.environ, **faketime_env(offset_file)))  # fmt: skip
    try:
        assert child.stdout is not None

        def offset_s() -> float:
            assert child.stdout is not None
            line = child.stdout.readline()
            return (int(line) - time.time_ns()) / 1e9  # <= the true offset (pipe delay)

        def reads(low: float, high: float) -> bool:
            return bool(np.median([offset_s() for _ in range(5)]) > low and
                        np.median([offset_s() for _ in range(5)]) < high)  # fmt: skip

        _poll(lambda: reads(0.15, 0.26), "the process's clock 250 ms ahead", 30.0)
        write_offset(offset_file, 0.0)
        _poll(lambda: reads(-0.1, 0.01), "the process's clock back to the real time", 30.0)
    finally:
        child.kill()
        child.wait()
        if child.stdout is not None:
            child.stdout.close()
