"""The exceptions unjam raises, in one hierarchy::

    UnjamError                  base of everything below
    +-- ConfigError             a configuration value or scenario file is invalid
    |                           (.path, .field, .problem)
    +-- WireError               bytes on the bus are not a valid unjam message
    |                           (.topic, .problem)
    +-- LogError                an MCAP log cannot be read (.path, .problem)
    +-- HostError               a test host (network namespace) could not be made, changed
                                or removed (.command, .problem)

The control loop itself never raises: solver failures are values (see
``agent.control.qp.QpResult``) and the agent falls back to a safe stop.
"""

from __future__ import annotations


class UnjamError(Exception):
    """Base class of every error unjam raises on purpose."""


class ConfigError(UnjamError, ValueError):
    """An invalid configuration value, naming the file (if any), the field and the problem."""

    def __init__(self, *, field: str, problem: str, path: str | None = None) -> None:
        self.path = path
        self.field = field
        self.problem = problem
        where = f"{path}: " if path else ""
        super().__init__(f"{where}{field}: {problem}")

    def in_file(self, path: str, prefix: str = "") -> ConfigError:
        """The same error, located in ``path`` (and under table ``prefix``)."""
        name = f"{prefix}.{self.field}" if prefix else self.field
        return ConfigError(field=name, problem=self.problem, path=path)


class WireError(UnjamError, ValueError):
    """Bytes that do not decode as an unjam message of the expected type."""

    def __init__(self, *, problem: str, topic: str = "") -> None:
        self.topic = topic
        self.problem = problem
        super().__init__(f"{topic + ': ' if topic else ''}{problem}")


class LogError(UnjamError):
    """An MCAP log that cannot be read at all (not MCAP, or no readable records)."""

    def __init__(self, *, path: str, problem: str) -> None:
        self.path = path
        self.problem = problem
        super().__init__(f"{path}: {problem}")


class HostError(UnjamError):
    """A command that makes, changes or removes a test host failed (``ip``, ``nft``, a
    fault-injection proxy), or this process may not run it (not root)."""

    def __init__(self, *, command: str, problem: str) -> None:
        self.command = command
        self.problem = problem
        super().__init__(f"{command}: {problem}")
