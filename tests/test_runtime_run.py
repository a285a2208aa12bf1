"""``unjam run``: whole fleets as separate processes over Zenoh on loopback.

Each run starts an embedded router on a free loopback port, the recorder, the sim
backend and one agent process per robot. Deadlines are generous (a loaded 2-core
machine); conditions are polled, and no child may outlive its run.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from agent.errors import LogError
from agent.runtime.process_support import PARENT_ENV
from agent.runtime.zenoh_config import (
    ZenohSettings,
    free_tcp_port,
    loopback_endpoint,
    open_router,
    open_session,
)
from agent.runtime.zenoh_transport import ZenohTransport
from agent.wire import keys
from agent.wire.mcap_log import read_log
from agent.wire.messages import EventKind, MocapPose, RobotState
from sim_backend.fleet.fleet_bench import TARGET_AGE_P99_MS, TARGET_ON_TIME
from sim_backend.fleet.orchestrator import RunOptions, RunResult, run_fleet

RUN_TIMEOUT_S = 150.0


def _processes_started_by(pid: int) -> list[int]:
    """Live processes whose environment names ``pid`` as their fleet parent."""
    tag = f"{PARENT_ENV}={pid}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if tag in (entry / "environ").read_bytes().split(b"\0"):
                state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
                if state != "Z":
                    found.append(int(entry.name))
        except OSError:
            continue
    return found


def _kill_all(pids: list[int]) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass  # gone meanwhile


def _child_logs(tmp: Path) -> str:
    """The tail of every child's log under ``tmp``: where a failed run says why."""
    return "\n".join(f"--- {log}\n{log.read_text(errors='replace')[-1500:]}"
                     for log in sorted(tmp.glob("**/*.log")))


def _unjam_run(tmp: Path, *args: str, timeout_s: float = RUN_TIMEOUT_S
               ) -> tuple[dict[str, object], int]:  # fmt: skip
    argv = [sys.executable, "-m", "agent.cli", "run", *args, "--json", "--quiet",
            "--out", str(tmp)]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
            _kill_all(_processes_started_by(proc.pid))  # orphaned by the kill
    assert proc.returncode == 0, (out.decode()[-3000:], err.decode()[-3000:], _child_logs(tmp))
    left = _processes_started_by(proc.pid)
    assert left == [], [Path(f"/proc/{p}/cmdline").read_bytes() for p in left]
    return json.loads(out), proc.pid


def test_swap3_with_shaping_completes_and_writes_a_readable_log(tmp_path: Path) -> None:
    result, _ = _unjam_run(tmp_path, "swap3", "--shaping", "on")
    assert result["reason"] == "completed" and result["success"] is True
    assert result["clean"] is True and result["collisions"] == 0
    assert result["robots_at_goal"] == 3
    completion = result["completion_time_s"]
    assert isinstance(completion, float) and completion > 0
    gap = result["min_robot_gap_m"]
    assert isinstance(gap, float) and gap > 0
    for name in ("path_length_m", "cycle_time_us", "min_obstacle_gap_m", "risk_time_share"):
        assert name in result
    contents = read_log(str(result["mcap"]))
    assert contents.complete and not contents.problems
    states = contents.table(RobotState).rows
    assert sorted(set(states["robot_id"].tolist())) == [0, 1, 2]
    assert states["at_goal"].any()
    assert len(contents.table(MocapPose).rows) > 0
    info = contents.run_info()
    assert info is not None and info.shaping and info.n_robots == 3
    assert contents.scene is not None


def test_swap3_without_shaping_does_not_complete(tmp_path: Path) -> None:
    result, _ = _unjam_run(tmp_path, "swap3", "--shaping", "off", "--duration", "12")
    assert result["reason"] == "duration" and result["success"] is False, result
    assert result["clean"] is True and result["robots_at_goal"] == 0, result
    share = result["risk_time_share"]
    assert isinstance(share, dict) and share["weak_deadlock"] > 0.5, result
    # each agent names its stall on the bus, and the recorder logs it; none ends
    events = [e for _, e in read_log(str(result["mcap"])).events()]
    started = {e.robot_id for e in events if e.kind == EventKind.STALL_STARTED}
    assert started == {0, 1, 2}, events
    assert not [e for e in events if e.kind == EventKind.STALL_ENDED]
    stalled, longest = result["stalled_robot_s"], result["longest_stall_s"]
    assert isinstance(stalled, float) and isinstance(longest, float)
    assert 0.0 < longest <= stalled <= 3 * longest + 1e-9, result  # open to the run's end


def test_swap3_with_the_cbf_cd_method_completes_as_a_fleet(tmp_path: Path) -> None:
    result, _ = _unjam_run(tmp_path, "swap3", "--method", "cbf-cd")
    assert result["reason"] == "completed" and result["success"] is True, result
    assert result["clean"] is True and result["collisions"] == 0, result
    assert (result["method"], result["shaping"]) == ("cbf-cd", False)
    contents = read_log(str(result["mcap"]))
    info = contents.run_info()
    assert info is not None and not info.shaping
    assert json.loads(info.params_json)["method"] == "cbf-cd"


@pytest.mark.slow
def test_narrow_passage_agents_say_when_their_stalls_end(tmp_path: Path) -> None:
    """With shaping on the pair of Fig. 23 b stalls, and the stalls end as one robot gives
    way; the run's stall figures are the logged intervals'."""
    result, _ = _unjam_run(tmp_path, "narrow-passage", "--shaping", "on")
    assert result["clean"] is True and result["collisions"] == 0, result
    events = [e for _, e in read_log(str(result["mcap"])).events()]
    kinds = [e.kind for e in events]
    assert EventKind.STALL_STARTED in kinds and EventKind.STALL_ENDED in kinds, events
    ended = sum(e.value for e in events if e.kind == EventKind.STALL_ENDED)
    stalled = result["stalled_robot_s"]
    assert isinstance(stalled, float) and stalled >= ended - 1e-6


def _wait(condition: Callable[[], bool], what: str, thread: threading.Thread,
          deadline_s: float = 90.0) -> None:  # fmt: skip
    end = time.monotonic() + deadline_s
    while not condition():
        if not thread.is_alive():
            pytest.fail(f"the run ended while waiting for {what}")
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.1)


def _logged_states(tmp: Path) -> np.ndarray | None:
    """The states the run's log in ``tmp`` holds so far; ``None`` while there is no log
    or the recorder has yet to write its first records (it creates the file first: a
    log that never becomes readable fails its test by the wait's deadline)."""
    logs = list(tmp.glob("*.mcap"))
    if not logs:
        return None
    try:
        return read_log(logs[0], warn=False).table(RobotState).rows
    except LogError:
        return None


def _agent_pid(robot_id: int) -> int | None:
    for pid in _processes_started_by(os.getpid()):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"agent" in argv and argv[argv.index(b"--id") + 1] == str(robot_id).encode():
            return pid
    return None


def test_killing_one_agent_leaves_the_others_safe_and_the_run_ends_cleanly(
    tmp_path: Path,
) -> None:
    stop = threading.Event()
    results: list[RunResult] = []
    options = RunOptions(scenario="swap3", shaping=True, duration_s=15.0, out_dir=tmp_path,
                         progress=False)  # fmt: skip
    thread = threading.Thread(target=lambda: results.append(run_fleet(options, stop)))
    thread.start()
    try:
        def robot_1_moving() -> bool:
            rows = _logged_states(tmp_path)
            if rows is None:
                return False
            moving = rows[(rows["robot_id"] == 1) & (rows["goal_error"] < 3.7)]
            return len(moving) > 0

        _wait(robot_1_moving, "robot 1 to be on its way", thread)
        pid = _agent_pid(1)
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        thread.join(timeout=120.0)
        assert not thread.is_alive()
    finally:
        stop.set()
        thread.join(timeout=60.0)
    assert _processes_started_by(os.getpid()) == []
    (result,) = results
    assert result.lost_agents == (1,)
    assert result.clean and result.reason in ("completed", "duration")
    metrics = result.metrics
    assert metrics is not None and metrics.collisions == 0
    assert metrics.min_robot_gap_m is not None and metrics.min_robot_gap_m > -1e-3
    contents = read_log(result.mcap)
    kinds = {(e.robot_id, e.kind, e.other) for _, e in contents.events()}
    assert (1, EventKind.WATCHDOG_STOP, None) in kinds  # the backend stopped its wheels
    assert (0, EventKind.NEIGHBOUR_LOST, 1) in kinds or (2, EventKind.NEIGHBOUR_LOST, 1) in kinds


def _start_unjam_run(tmp: Path) -> subprocess.Popen[bytes]:
    argv = [sys.executable, "-m", "agent.cli", "run", "swap3", "--shaping", "off",
            "--duration", "120", "--json", "--quiet", "--out", str(tmp)]  # fmt: skip
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for_states(tmp: Path, proc: subprocess.Popen[bytes], deadline_s: float = 90.0) -> None:
    end = time.monotonic() + deadline_s
    while True:
        rows = _logged_states(tmp)
        if rows is not None and len(rows) >= 3:
            return
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert time.monotonic() < end, "timed out waiting for states in the log"
        time.sleep(0.1)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_unjam_run_stops_cleanly_on_a_signal(tmp_path: Path, sig: signal.Signals) -> None:
    proc = _start_unjam_run(tmp_path)
    try:
        _wait_for_states(tmp_path, proc)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, (out.decode()[-3000:], err.decode()[-3000:], _child_logs(tmp_path))
    result = json.loads(out)
    assert result["reason"] == "interrupted" and result["clean"] is True, _child_logs(tmp_path)
    assert read_log(str(result["mcap"])).complete
    assert _processes_started_by(proc.pid) == []


def test_children_of_a_killed_orchestrator_stop_by_themselves(tmp_path: Path) -> None:
    proc = _start_unjam_run(tmp_path)
    try:
        _wait_for_states(tmp_path, proc)
        assert len(_processes_started_by(proc.pid)) == 5  # recorder, backend, 3 agents
        proc.kill()
        proc.communicate()
        end = time.monotonic() + 60.0
        while _processes_started_by(proc.pid) and time.monotonic() < end:
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for pid in _processes_started_by(proc.pid):  # never leave one behind
            os.kill(pid, signal.SIGKILL)
    assert _processes_started_by(proc.pid) == []
    (log,) = tmp_path.glob("*.mcap")
    assert len(read_log(log, warn=False).table(RobotState).rows) >= 3


@pytest.mark.slow
@pytest.mark.parametrize("lossy", [False, True], ids=["perfect-link", "loss20-delay50ms"])
def test_circle20_with_shaping_is_safe_and_completes(tmp_path: Path, lossy: bool) -> None:
    """Most runs complete in 26-40 s. About one in ten holds a knot of robots in weak
    deadlocks, each reversing its command every cycle, for tens of seconds (one run:
    65 s, with 18 of 20 robots at their goals when 120 s were up), which is why the run
    gets 300 s (bench/RESULTS.md, Navigation)."""
    radio = ["--loss", "0.2", "--delay-ms", "50"] if lossy else []
    result, _ = _unjam_run(tmp_path, "circle20", "--shaping", "on", "--duration", "300", *radio,
                           timeout_s=420.0)  # fmt: skip
    assert result["clean"] is True
    assert result["collisions"] == 0
    gap = result["min_robot_gap_m"]
    assert isinstance(gap, float) and gap > -1e-3
    obstacle_gap = result["min_obstacle_gap_m"]
    assert isinstance(obstacle_gap, float) and obstacle_gap > -1e-3
    assert result["success"] is True, f"{result['robots_at_goal']}/20 at goal"


def test_unjam_run_can_use_an_external_router_and_a_fleet_name(
    tmp_path: Path, router_process: int
) -> None:
    result, _ = _unjam_run(tmp_path, "swap3", "--connect", loopback_endpoint(router_process),
                           "--fleet", "site-a")  # fmt: skip
    assert result["success"] is True and result["clean"] is True
    contents = read_log(str(result["mcap"]))
    assert len(contents.table(RobotState).rows) > 0


def test_bench_fleet_reports_its_fields(tmp_path: Path) -> None:
    argv = [sys.executable, "-m", "agent.cli", "bench", "fleet", "--agents", "3", "--duration",
            "4", "--largest", "--json"]  # fmt: skip
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
                          cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    assert set(out) == {"runs", "largest_sustained"} and len(out["runs"]) == 1
    result = out["runs"][0]
    # The search ran the one size asked for: 3 if that run met the target, else none.
    met = (result["on_time_share"] >= TARGET_ON_TIME
           and result["state_age_ms"]["p99"] <= TARGET_AGE_P99_MS)  # fmt: skip
    assert out["largest_sustained"] == (3 if met else None)
    assert result["target_met"] is met
    assert result["agents"] == 3 and result["agents_reporting"] == 3
    # Rates and ages are the machine's (a loaded one is slower), never beyond the loop's.
    assert 0.0 < result["rate_hz"] <= 20.0 * 1.05 and 0 <= result["on_time_share"] <= 1
    assert set(result["state_age_ms"]) == {"p50", "p99"}
    # The fleet's percentiles pool every agent's ages (how: tests/test_fleet_bench.py). In
    # a run this short the pooled p99 is not bounded by the worst agent's: each agent has
    # about one age above its own 99th percentile, and the pool's p99 falls among the
    # three agents' largest ages (one such run: pose ages 53.8 ms pooled, 45.3 ms worst).
    assert result["agents_pooled"] == 3
    for name in ("state_age_ms", "pose_age_ms"):
        ages = result[name]
        assert 0 <= ages["p50"] <= ages["p99"] and math.isfinite(ages["p99"])
    assert math.isfinite(result["state_age_worst_agent_p99_ms"])  # every agent reported
    assert result["cpu_cores_per_agent"] == pytest.approx(result["agent_cpu_cores"] / 3,
                                                          abs=1e-3)  # fmt: skip
    for name in ("rss_mb_per_agent", "cpu_cores", "startup_s", "cpu_cores_per_agent"):
        assert result[name] > 0
    assert result["rss_mb_per_agent"] > 10.0
    assert result["cpu_cores"] <= (os.cpu_count() or 1) + 0.5  # a mean over the run
    step = result["controller_step_cpu_us"]  # the machine's speed before the run
    assert 0.0 < step["p50"] <= step["p99"]
    assert result["window"] == "steady"  # three agents all see each other come up
    assert isinstance(result["pose_stops"], int) and result["pose_stops"] >= 0
    whole = result["whole_run"]
    assert set(result["pose_age_ms"]) == {"p50", "p99"}
    assert set(whole) == {"rate_hz", "on_time_share", "state_age_ms", "pose_age_ms",
                          "state_age_worst_agent_p99_ms", "pose_age_worst_agent_p99_ms",
                          "agent_cpu_cores"}  # fmt: skip
    assert 0 <= whole["on_time_share"] <= 1 and set(whole["state_age_ms"]) == {"p50", "p99"}


def test_a_run_whose_agents_cannot_start_fails_fast_and_cleanly(tmp_path: Path) -> None:
    options = RunOptions(scenario="swap3", duration_s=60.0, out_dir=tmp_path, progress=False,
                         extra_agent_args=("--comm-radius", "0.5"))  # below the sensing reach
    result = run_fleet(options)
    assert result.reason.startswith("failed: not every agent came up")
    assert "exited: agent-" in result.reason  # noticed an exit rather than waiting it out
    assert _processes_started_by(os.getpid()) == []
    assert result.exit_codes["recorder"] == 0 and result.exit_codes["sim-backend"] == 0


def test_agents_of_a_partial_fleet_reach_their_steady_state(tmp_path: Path) -> None:
    # circle20 with 3 robots running: each agent waits for those 3, not for all 20.
    options = RunOptions(scenario="circle20", robots=3, duration_s=4.0, out_dir=tmp_path,
                         progress=False, stop_when_done=False, record=False)  # fmt: skip
    result = run_fleet(options)
    assert result.clean and sorted(result.agent_metrics) == [0, 1, 2]
    for metrics in result.agent_metrics.values():
        assert metrics["steady_cycles"] > 0
        assert metrics["steady_cycles"] <= metrics["cycles"]


def test_a_run_refuses_a_fleet_name_already_running_on_its_router(tmp_path: Path) -> None:
    """Two runs of one fleet name on one router would drive each other's robots (two
    backends, two agents per id): the second is refused before it starts anything."""
    port = free_tcp_port()
    router = open_router(port)
    try:
        settings = ZenohSettings.client_of(loopback_endpoint(port))
        with ZenohTransport(open_session(settings.to_config(), timeout_s=30)) as other, \
                ZenohTransport(open_session(settings.to_config(), timeout_s=30)) as probe:
            other.declare_liveliness(keys.alive_key("site-b", 0))  # a robot of that fleet
            _wait(lambda: bool(probe.alive_tokens(keys.all_alive_expr("site-b"))),
                  "the router to know the other fleet's robot",  # as a running fleet is
                  threading.current_thread())
            result = run_fleet(RunOptions(scenario="swap3", out_dir=tmp_path, progress=False,
                                          connect=(loopback_endpoint(port),),
                                          fleet="site-b"))  # fmt: skip
    finally:
        router.close()  # type: ignore[no-untyped-call]
    assert result.reason.startswith("failed: fleet 'site-b' is already running")
    assert not result.ok and "another --fleet" in result.reason
    assert _processes_started_by(os.getpid()) == []


def _hostile(out: Path) -> tuple[str, ...]:
    """The hostile client of ``unjam bench hostile`` on swap3: 1 MB reliable BLOCK puts
    on state keys twice a second, 1,000 junk messages a second on every key kind."""
    return (sys.executable, "-m", "sim_backend.fleet.hostile", "--robots", "3",
            "--big-hz", "2", "--junk-per-s", "1000", "--out", str(out))  # fmt: skip


def test_a_robot_flooding_oversized_and_junk_messages_leaves_the_fleet_its_rate(
    tmp_path: Path,
) -> None:
    """The hostile client with robot 0's credentials (a robot gone bad) on the embedded
    router from the moment the agents are up: every robot's states keep coming, never
    silent for 2 s (before the bounds: one such put stopped every state for over 60 s),
    and the run completes without a collision. (Watchdog stops, which a loaded machine
    causes without any flood, are measured by ``unjam bench hostile``.)"""
    out = tmp_path / "hostile.json"
    result = run_fleet(RunOptions(scenario="swap3", out_dir=tmp_path, progress=False,
                                  companion=_hostile(out), companion_as="robot-0"))  # fmt: skip
    assert result.reason == "completed" and result.ok, result
    assert result.metrics is not None and result.metrics.collisions == 0
    sent = json.loads(out.read_text())
    assert sent["connected"] and sent["big"] >= 1 and sent["junk"] >= 100  # the flood ran
    contents = read_log(result.mcap)
    info = contents.run_info()
    assert info is not None
    ended = [e.stamp_ns for _, e in contents.events() if e.kind == EventKind.RUN_ENDED]
    states = contents.table(RobotState).rows
    for rid in (0, 1, 2):
        stamps = np.sort(states["stamp_ns"][states["robot_id"] == rid])
        stamps = stamps[(stamps >= info.stamp_ns) & (stamps <= ended[0])]
        assert stamps.size > 0
        # the longest silence of each robot's states during the run [s]
        assert np.diff(stamps).max() / 1e9 < 2.0


def test_the_embedded_router_refuses_a_stranger_and_leaves_no_credentials(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same client without credentials never gets a session: refused from the start
    to the end of the run, which completes; the run's credentials (0600 files in a 0700
    directory of their own) are gone once it has ended."""
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    out = tmp_path / "hostile.json"
    result = run_fleet(RunOptions(scenario="swap3", out_dir=tmp_path / "runs", progress=False,
                                  companion=_hostile(out)))  # fmt: skip
    assert result.reason == "completed" and result.ok, result
    sent = json.loads(out.read_text())
    assert not sent["connected"] and sent["refused"] >= 1, sent
    assert sent["big"] == sent["junk"] == 0
    assert list((tmp_path / "tmp").iterdir()) == []
