"""Chaos plans: every shipped plan loads; every mistake names the file and the field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.errors import ConfigError
from sim_backend.chaos.plan import FAULT_KINDS, Topology, load_plan, shipped_plans
from sim_backend.chaos.report import PROGRESS_M, recovery_s


def test_every_shipped_plan_loads_and_together_they_cover_every_fault() -> None:
    plans = [load_plan(p) for p in shipped_plans()]
    assert {f.kind for p in plans for f in p.faults} == set(FAULT_KINDS)
    assert all(p.scenario.name == "circle20" and len(p.scenario.robots) == 20 for p in plans)
    assert {p.topology.transport for p in plans} == {"tcp", "udp"}
    assert {p.topology.routers for p in plans} == {"mesh", "clients"}
    targets = {t for p in plans for f in p.faults if f.kind in ("restart", "pause")
               for t in f.target}  # fmt: skip
    assert {"backend", "recorder", "router:1", "router:hub", "robot:3"} <= targets


def _plan(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "plan.toml"
    path.write_text('scenario = "circle20"\n' + text, encoding="utf-8")
    return path


@pytest.mark.parametrize(("text", "field", "words"), [
    ("[topology]\nhosts = 0\n", "topology.hosts", "not in"),
    ("[topology]\nrouters = 'star'\n", "topology.routers", "'star'"),
    ("[topology]\nspeed = 1\n", "topology.speed", "unknown key"),
    ("colour = 1\n", "colour", "unknown key"),
    ("[[faults]]\nkind = 'flood'\nstart_s = 1\nend_s = 2\ntarget = 'all'\n",
     "faults[0].kind", "'flood'"),
    ("[[faults]]\nkind = 'loss'\nstart_s = 1\nend_s = 2\ntarget = 'all'\n",
     "faults[0].loss", "not a number"),
    ("[[faults]]\nkind = 'loss'\nloss = 1.5\nstart_s = 1\nend_s = 2\ntarget = 'all'\n",
     "faults[0].loss", "not in"),
    ("[[faults]]\nkind = 'pause'\nstart_s = 3\nend_s = 2\ntarget = 'robot:1'\n",
     "faults[0].end_s", "not after"),
    ("[[faults]]\nkind = 'pause'\nstart_s = 3\ntarget = 'robot:1'\n",
     "faults[0].end_s", "required"),
    ("[[faults]]\nkind = 'kill'\nstart_s = 3\nend_s = 4\ntarget = 'robot:1'\n",
     "faults[0].end_s", "for good"),
    ("[[faults]]\nkind = 'pause'\nstart_s = 3\nend_s = 4\ntarget = 'robot:99'\n",
     "faults[0].target", "no such robot"),
    ("[[faults]]\nkind = 'partition'\nstart_s = 3\nend_s = 4\ntarget = 'host:7'\n",
     "faults[0].target", "no such host"),
    ("[[faults]]\nkind = 'clock'\noffset_ms = 5\nstart_s = 3\nend_s = 4\ntarget = 'hub'\n",
     "faults[0].target", "not a target of 'clock'"),
    ("[topology]\ntransport = 'udp'\n[[faults]]\nkind = 'latency'\ndelay_ms = 5\n"
     "start_s = 3\nend_s = 4\ntarget = 'all'\n", "faults[0].kind", "TCP links only"),
    ("[topology]\nrouters = 'clients'\n[[faults]]\nkind = 'restart'\nstart_s = 3\n"
     "end_s = 4\ntarget = 'router:1'\n", "faults[0].target", "no router of their own"),
    ("[[faults]]\nkind = 'bandwidth'\nkbit_s = 64\nkbit_s_per_robot = 8\nstart_s = 3\n"
     "end_s = 4\ntarget = 'all'\n", "faults[0].kbit_s", "exactly one"),
    ("[[faults]]\nkind = 'partition'\nstart_s = 3\nend_s = 4\ntarget = 'host:1'\n"
     "other = ['host:1']\n", "faults[0].other", "both sides"),
    ("[[faults]]\nkind = 'loss'\nloss = 0.1\nstart_s = 1\nend_s = 2\ntarget = 'all'\n"
     "delay_ms = 5\n", "faults[0].delay_ms", "unknown key"),
])  # fmt: skip
def test_a_mistake_names_the_file_and_the_field(tmp_path: Path, text: str, field: str,
                                                words: str) -> None:  # fmt: skip
    path = _plan(tmp_path, text)
    with pytest.raises(ConfigError) as caught:
        load_plan(path)
    assert caught.value.path == str(path)
    assert caught.value.field == field
    assert words in caught.value.problem


def test_a_plan_that_is_not_toml_says_so(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("scenario = [", encoding="utf-8")
    with pytest.raises(ConfigError, match="not valid TOML") as caught:
        load_plan(path)
    assert caught.value.path == str(path)


def test_robots_are_placed_in_contiguous_blocks_over_the_hosts() -> None:
    assert Topology(hosts=2).placement([0, 1, 2]) == {0: 1, 1: 1, 2: 2}
    placed = Topology(hosts=4).placement(list(range(20)))
    assert [sum(1 for h in placed.values() if h == k) for k in (1, 2, 3, 4)] == [5, 5, 5, 5]
    assert placed[4] == 1 and placed[5] == 2


def test_recovery_is_the_start_of_the_first_progress_after_the_last_fault() -> None:
    # two robots on a line toward x = 10: robot 0 moves all along, robot 1 stands still
    # until t = 2 s and then moves at 0.5 m/s; the fault ended at t = 1 s
    t = np.arange(0, 5.0, 0.02)
    stamps = (t * 1e9).astype(np.int64)
    x0 = 0.5 * t
    x1 = np.where(t < 2.0, 0.0, 0.5 * (t - 2.0))
    poses = np.zeros((t.size, 2, 3))
    poses[:, 0, 0], poses[:, 1, 0] = x0, x1
    done = np.zeros((t.size, 2), dtype=bool)
    goals = np.array([[10.0, 0.0], [10.0, 0.0]])
    movable = np.array([True, True])
    got = recovery_s(stamps, poses, done, goals, movable, int(1e9))
    # robot 1 covers PROGRESS_M in a 0.5 s window that starts before it moves
    assert got == pytest.approx(2.0 + PROGRESS_M / 0.5 - 0.5 - 1.0, abs=0.03)
    assert recovery_s(stamps, poses, done, goals, np.array([True, False]), int(1e9)) == 0.0
    still = poses.copy()
    still[:, 1, 0] = 0.0
    assert recovery_s(stamps, still, done, goals, movable, int(1e9)) is None
