"""The runtime's subcommands parse as documented and fail with messages, not tracebacks."""

from __future__ import annotations

import subprocess
import sys

import pytest

from agent.cli import build_parser
from agent.errors import ConfigError
from agent.runtime.agent_process import AgentOptions
from agent.runtime.process_support import first_robots
from sim_backend.scenario import load_scenario


def test_unjam_run_without_arguments_is_swap3_with_shaping() -> None:
    args = build_parser().parse_args(["run"])
    assert (args.scenario, args.shaping, args.robots, args.json) == ("swap3", True, None, False)


def test_every_fleet_command_takes_the_zenoh_flags() -> None:
    parser = build_parser()
    flags = ["--mode", "client", "--connect", "tcp/127.0.0.1:7447", "--cfg", "a/b:1"]
    for argv in (["agent", "--id", "0", "--scenario", "swap3"], ["sim-backend", "--scenario",
                 "swap3"], ["record", "--out", "x.mcap"], ["router"]):  # fmt: skip
        args = parser.parse_args([*argv, *flags])
        assert (args.mode, args.connect, args.cfg) == ("client", ["tcp/127.0.0.1:7447"],
                                                       ["a/b:1"])  # fmt: skip
    assert build_parser().parse_args(["bench", "fleet", "--agents", "10", "25"]).agents == [10, 25]


def test_first_robots_keeps_a_prefix_and_rejects_too_many() -> None:
    scenario = load_scenario("circle20")
    assert [r.id for r in first_robots(scenario, 3).robots] == [0, 1, 2]
    assert first_robots(scenario, None) is scenario
    with pytest.raises(ConfigError, match="--robots"):
        first_robots(scenario, 21)


def test_agent_options_name_the_bad_field() -> None:
    with pytest.raises(ConfigError, match="rate_hz"):
        AgentOptions(robot_id=0, rate_hz=0.0)
    with pytest.raises(ConfigError, match="margin_m"):
        AgentOptions(robot_id=0, margin_m=-1.0)


def test_an_agent_for_a_robot_not_in_the_scenario_fails_with_a_message() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "agent.runtime.cli", "agent", "--id", "9", "--scenario", "swap3",
         "--connect", "tcp/127.0.0.1:1", "--mode", "client"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2
    assert "no robot 9" in result.stderr and "Traceback" not in result.stderr


def test_the_radio_range_follows_the_fleets_sensing_reach() -> None:
    from agent.runtime.agent_process import radio_range

    assert radio_range(load_scenario("swap3"), AgentOptions(robot_id=0)) == (2.0, 1.0)
    comm, cell = radio_range(load_scenario("narrow-passage"), AgentOptions(robot_id=0))
    assert comm == pytest.approx(11.0) and cell == pytest.approx(5.5)
    with pytest.raises(ConfigError, match="comm_radius"):
        radio_range(load_scenario("swap3"), AgentOptions(robot_id=0, comm_radius=1.5))
