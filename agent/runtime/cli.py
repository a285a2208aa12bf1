"""Subcommands of this package for the ``unjam`` console script."""

from __future__ import annotations

import argparse
from typing import Any

SubParsers = "argparse._SubParsersAction[argparse.ArgumentParser]"


def register(commands: Any, bench: Any) -> None:
    """Add this package's subcommands to ``commands`` and benchmarks to ``bench``."""
    del commands, bench
    _ = argparse
