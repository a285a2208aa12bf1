"""The parser class of every ``unjam`` command: its help states each option's default.

Subparsers take the class of the parser they are added to, so building the top-level
parser with :class:`Parser` is enough for every subcommand. :func:`run_commands` is the
``main`` of a module that runs only its own subcommands (``python -m agent.runtime.cli``).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from typing import Any

from agent.errors import UnjamError


class DefaultsFormatter(argparse.HelpFormatter):
    """Appends ``(default: X)`` to an option's help unless the text already speaks of its
    default, or it has none worth stating (``None``, ``False``, an empty list)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if (not action.option_strings or "default" in text or default is argparse.SUPPRESS
                or default is None or default is False or default == []):  # fmt: skip
            return action.help
        return f"{text} (default: %(default)s)" if text else "(default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` with :class:`DefaultsFormatter`."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", DefaultsFormatter)
        super().__init__(*args, **kwargs)


def run_commands(register: Callable[[Any, Any], None], description: str,
                 argv: Sequence[str] | None, *, bench: bool = False) -> int:
    """Parse ``argv`` for the subcommands ``register(commands, bench)`` adds (and ``bench``
    benchmarks if ``bench``) and run the chosen one; exit 2 on an :class:`UnjamError`."""
    parser = Parser(prog="unjam", description=description)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    benchmarks = None
    if bench:
        benchmarks = commands.add_parser("bench").add_subparsers(dest="bench", required=True)
    register(commands, benchmarks)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UnjamError as exc:
        parser.exit(2, f"unjam: error: {exc}\n")


__all__ = ["DefaultsFormatter", "Parser", "run_commands"]
