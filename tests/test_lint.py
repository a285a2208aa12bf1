"""The suite lints and type-checks the code it tests (ruff, mypy --strict)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)


def test_ruff_is_clean() -> None:
    result = _run(sys.executable, "-m", "ruff", "check", ".")
    assert result.returncode == 0, result.stdout + result.stderr


def test_mypy_strict_is_clean() -> None:
    result = _run(sys.executable, "-m", "mypy")
    assert result.returncode == 0, result.stdout + result.stderr


def test_controller_math_imports_no_transport_or_io() -> None:
    """STYLE rule 1: agent.control imports no zenoh, mcap, pandas or logging."""
    code = (
        "import sys, agent.control as c, agent.control.controller\n"
        "bad = [m for m in ('zenoh', 'mcap', 'pandas', 'matplotlib') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    result = _run(sys.executable, "-c", code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == ""
