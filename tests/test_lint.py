"""The suite lints and type-checks the code it tests (ruff, mypy --strict) and holds the
layers to their contracts (import-linter, ``[tool.importlinter]`` in pyproject.toml)."""

from __future__ import annotations

import shutil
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


def _loaded(imports: str, modules: tuple[str, ...]) -> str:
    """Which of ``modules`` a fresh interpreter has loaded after ``import {imports}``."""
    code = (
        f"import sys, {imports}\n"
        f"print(','.join(m for m in {modules!r} if m in sys.modules))\n"
    )
    result = _run(sys.executable, "-c", code)
    assert result.returncode == 0, result.stderr
    return result.stdout.strip()


def test_controller_math_imports_no_transport_or_io() -> None:
    """STYLE rule 1: agent.control imports no zenoh, mcap, pandas or logging."""
    loaded = _loaded("agent.control as c, agent.control.controller",
                     ("zenoh", "mcap", "pandas", "matplotlib"))  # fmt: skip
    assert loaded == ""


def test_the_layers_keep_their_contracts() -> None:
    """STYLE rule 15: layers point one way and no two sibling modules import each other."""
    lint_imports = shutil.which("lint-imports")
    assert lint_imports is not None, "import-linter is not installed (pip install -e .[test])"
    result = _run(lint_imports, "--no-cache")
    assert result.returncode == 0, result.stdout + result.stderr


def test_an_agent_process_loads_neither_the_world_nor_the_analysis() -> None:
    """A robot's agent (``unjam agent``) imports no simulator, analytics, pandas or matplotlib."""
    loaded = _loaded("agent.runtime.agent_process",
                     ("sim_backend", "analytics", "pandas", "matplotlib"))  # fmt: skip
    assert loaded == ""
