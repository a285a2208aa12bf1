"""The deployment files stay in step with the CLI they call."""

from __future__ import annotations

import shlex
import subprocess
from pathlib import Path

import pytest

from agent.cli import build_parser

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"


@pytest.mark.parametrize("script", ["pi/install.sh", "spawn-agents.sh"])
def test_shell_scripts_parse(script: str) -> None:
    subprocess.run(["bash", "-n", str(DEPLOY / script)], check=True)


@pytest.mark.parametrize("unit", ["pi/unjam-agent@.service", "pi/unjam-router.service"])
def test_systemd_units_call_valid_commands(unit: str) -> None:
    text = (DEPLOY / unit).read_text().replace("\\\n", " ")
    line = next(ln for ln in text.splitlines() if ln.startswith("ExecStart="))
    argv = shlex.split(line.removeprefix("ExecStart="))
    assert argv[0].endswith("/unjam")
    env = {"%i": "3", "${UNJAM_SCENARIO}": "swap3", "${UNJAM_FLEET}": "site",
           "${UNJAM_RATE_HZ}": "20", "${UNJAM_ROUTER}": "tcp/127.0.0.1:7447"}
    args = [env.get(a, a.replace("%i", "3")) for a in argv[1:]]
    parsed = build_parser().parse_args(args)
    assert parsed.command in {"agent", "router"}
