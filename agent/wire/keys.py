"""Every Zenoh key expression the fleet uses, built here and nowhere else.

Layout (``<fleet>`` one chunk naming the fleet, ``<id>`` a robot id in decimal)::

    unjam/<fleet>/state/<cx>/<cy>/<id>    RobotState of robot <id>, in spatial cell (cx, cy)
    unjam/<fleet>/cmd/<id>                VelocityCommand
    unjam/<fleet>/mocap/<id>              MocapPose
    unjam/<fleet>/event/<id>              Event (``fleet`` instead of an id: fleet-wide)
    unjam/<fleet>/metrics/<id>            Metrics (``fleet`` likewise)
    unjam/<fleet>/run                     RunInfo
    unjam/<fleet>/hold/<id>               Event OPERATOR_STOP / OPERATOR_RESUME of an
                                          operator (``fleet`` instead of an id: everyone)
    unjam/<fleet>/alive/<id>              liveliness token of a running agent
    unjam/_round_trip                     liveliness queried only for its round trip
                                          (no token is ever declared there)

State keys carry the cell ``(floor(x / cell_size), floor(y / cell_size))`` of the
publisher, so an agent subscribes only to the cells that intersect its communication
disc (:func:`neighbour_cell_keys`, one ``state/<cx>/<cy>/*`` each) and its network load
grows with local density, not with fleet size. It still filters by exact distance after
receiving.

Every key a robot publishes names it, states too: a router's access control (by the
certificate's common name, :mod:`agent.runtime.security`) then lets robot N publish
only under its own id, and an agent drops a state whose payload names another robot
than its key. The price is a wildcard per cell subscription: a sample on a key that the
receiving session never declared is matched again against every subscription of that
session, so the agents' Zenoh transport declares each state key it receives
(``KeyDeclarations`` in ``agent.runtime.zenoh_transport``). unjam 0.2 put the states of
a cell on the cell's one key, shared by its robots, which a router cannot tell apart
(``bench/RESULTS.md`` measures both layouts in ``unjam bench fleet``).
"""

from __future__ import annotations

import math
import re
from enum import Enum
from functools import lru_cache
from typing import NamedTuple, TypeAlias

from agent.errors import ConfigError, WireError

PREFIX = "unjam"
DEFAULT_FLEET = "default"
FLEET_WIDE = "fleet"
"""The id chunk of fleet-wide events and metrics."""
ROUND_TRIP_EXPR = f"{PREFIX}/_round_trip"
"""A liveliness key expression that nothing declares: a session queries it before
closing so that the answer, which comes back after everything it sent before, tells it
that those messages were taken in (see ``ZenohTransport.close``)."""
MAX_ROBOT_ID = 0xFFFF_FFFE

Cell: TypeAlias = tuple[int, int]

_FLEET_RE = re.compile(r"[A-Za-z0-9_.\-]+")


class Topic(Enum):
    """The kind of data under a key (its third chunk)."""

    STATE = "state"
    CMD = "cmd"
    MOCAP = "mocap"
    EVENT = "event"
    METRICS = "metrics"
    RUN = "run"
    ALIVE = "alive"
    HOLD = "hold"


class KeyInfo(NamedTuple):
    """What a fleet key names: ``robot_id`` is ``None`` for run and fleet-wide keys;
    ``cell`` is a state key's."""

    fleet: str
    topic: Topic
    robot_id: int | None
    cell: Cell | None


@lru_cache(maxsize=64)
def check_fleet(fleet: str) -> str:
    """``fleet`` if it is a valid single key chunk (letters, digits, ``_ . -``)."""
    if not isinstance(fleet, str) or not _FLEET_RE.fullmatch(fleet):
        raise ConfigError(
            field="fleet", problem=f"{fleet!r} must be letters, digits, '_', '.' or '-'"
        )
    return fleet


def _robot(robot_id: int) -> int:
    if isinstance(robot_id, bool) or not isinstance(robot_id, int):
        raise ConfigError(field="robot_id", problem=f"{robot_id!r} is not an integer")
    if not 0 <= robot_id <= MAX_ROBOT_ID:
        raise ConfigError(field="robot_id", problem=f"{robot_id} is not in [0, {MAX_ROBOT_ID}]")
    return robot_id


def _check_cell_size(cell_size: float) -> None:
    if not (math.isfinite(cell_size) and cell_size > 0):
        raise ConfigError(field="cell_size", problem=f"{cell_size!r} must be a number > 0 [m]")


def fleet_expr(fleet: str = DEFAULT_FLEET) -> str:
    """Everything the fleet publishes (what a recorder subscribes to)."""
    return f"{PREFIX}/{check_fleet(fleet)}/**"


def cell_of(x: float, y: float, cell_size: float) -> Cell:
    """The spatial cell holding position ``(x, y)`` [m; world], cells ``cell_size`` [m] wide."""
    _check_cell_size(cell_size)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ConfigError(field="position", problem=f"({x!r}, {y!r}) is not finite")
    return math.floor(x / cell_size), math.floor(y / cell_size)


def cells_within(x: float, y: float, radius: float, cell_size: float) -> list[Cell]:
    """Every cell that intersects the disc of ``radius`` [m] around ``(x, y)``, sorted."""
    if not (math.isfinite(radius) and radius >= 0):
        raise ConfigError(field="radius", problem=f"{radius!r} must be a number >= 0 [m]")
    cx0, cy0 = cell_of(x - radius, y - radius, cell_size)
    cx1, cy1 = cell_of(x + radius, y + radius, cell_size)
    r2 = radius * radius
    # Squared distance from the centre to each row's and each column's nearest point
    # (an agent follows its disc every 10 cm of travel: one square per row, not per cell).
    rows = [(cy, dy * dy) for cy, dy in _gaps(y, cy0, cy1, cell_size)]
    cells: list[Cell] = []
    for cx, dx in _gaps(x, cx0, cx1, cell_size):
        dx2 = dx * dx
        cells += [(cx, cy) for cy, dy2 in rows if dx2 + dy2 <= r2]
    return cells


def _gaps(at: float, first: int, last: int, cell_size: float) -> list[tuple[int, float]]:
    """``(index, distance [m])`` from coordinate ``at`` to the nearest point of each cell
    ``first..last`` on its axis."""
    gaps = []
    for i in range(first, last + 1):
        below, above = i * cell_size - at, at - (i + 1) * cell_size
        gaps.append((i, below if below > 0.0 else above if above > 0.0 else 0.0))
    return gaps


def state_key(fleet: str, cell: Cell, robot_id: int) -> str:
    """Where robot ``robot_id`` in ``cell`` publishes its state."""
    cx, cy = cell
    return f"{PREFIX}/{check_fleet(fleet)}/state/{int(cx)}/{int(cy)}/{_robot(robot_id)}"


def cell_states_expr(fleet: str, cell: Cell) -> str:
    """The states of every robot in ``cell``: what the agents around it subscribe to."""
    cx, cy = cell
    return f"{PREFIX}/{check_fleet(fleet)}/state/{int(cx)}/{int(cy)}/*"


def neighbour_cell_keys(
    fleet: str, x: float, y: float, radius: float, cell_size: float
) -> list[str]:
    """The state expressions of every cell that a state published within ``radius`` [m]
    of ``(x, y)`` can be in."""
    return [cell_states_expr(fleet, c) for c in cells_within(x, y, radius, cell_size)]


def all_states_expr(fleet: str = DEFAULT_FLEET) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/state/*/*/*"


def robot_states_expr(fleet: str, robot_id: int) -> str:
    """Every state key of robot ``robot_id``, in any cell (what access control lets it
    publish)."""
    return f"{PREFIX}/{check_fleet(fleet)}/state/*/*/{_robot(robot_id)}"


def older_states_expr(fleet: str = DEFAULT_FLEET) -> str:
    """The state keys of unjam 0.2, one per cell shared by its robots
    (``state/<cx>/<cy>``). Agents of the two layouts do not hear each other's states, so
    an agent listens here only to say so (nothing matches in a fleet of one version)."""
    return f"{PREFIX}/{check_fleet(fleet)}/state/*/*"


def cmd_key(fleet: str, robot_id: int) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/cmd/{_robot(robot_id)}"


def all_cmds_expr(fleet: str = DEFAULT_FLEET) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/cmd/*"


def mocap_key(fleet: str, robot_id: int) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/mocap/{_robot(robot_id)}"


def all_mocap_expr(fleet: str = DEFAULT_FLEET) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/mocap/*"


def _who(robot_id: int | None) -> str:
    """A robot's key chunk, or the fleet-wide one for ``None``."""
    return FLEET_WIDE if robot_id is None else str(_robot(robot_id))


def event_key(fleet: str, robot_id: int | None) -> str:
    """Events about ``robot_id``, or fleet-wide events when it is ``None``."""
    return f"{PREFIX}/{check_fleet(fleet)}/event/{_who(robot_id)}"


def all_events_expr(fleet: str = DEFAULT_FLEET) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/event/*"


def metrics_key(fleet: str, robot_id: int | None) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/metrics/{_who(robot_id)}"


def all_metrics_expr(fleet: str = DEFAULT_FLEET) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/metrics/*"


def run_key(fleet: str = DEFAULT_FLEET) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/run"


def hold_key(fleet: str, robot_id: int | None) -> str:
    """An operator's stop or resume of ``robot_id``, or of the whole fleet for ``None``."""
    return f"{PREFIX}/{check_fleet(fleet)}/hold/{_who(robot_id)}"


def all_holds_expr(fleet: str = DEFAULT_FLEET) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/hold/*"


def alive_key(fleet: str, robot_id: int) -> str:
    """The liveliness token a running agent declares."""
    return f"{PREFIX}/{check_fleet(fleet)}/alive/{_robot(robot_id)}"


def all_alive_expr(fleet: str = DEFAULT_FLEET) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/alive/*"


def _decimal(chunk: str, key: str, what: str, *, signed: bool = False) -> int:
    digits = chunk[1:] if signed and chunk.startswith("-") else chunk
    if not (digits.isascii() and digits.isdigit()) or (len(digits) > 1 and digits[0] == "0"):
        raise WireError(problem=f"{what} {chunk!r} is not a decimal integer", topic=key)
    return int(chunk)


def _parse_id(chunk: str, key: str, *, fleet_wide: bool = False) -> int | None:
    if fleet_wide and chunk == FLEET_WIDE:
        return None
    value = _decimal(chunk, key, "robot id")
    if value > MAX_ROBOT_ID:
        raise WireError(problem=f"robot id {value} is out of range", topic=key)
    return value


_ARITY = {
    Topic.STATE: 6,
    Topic.CMD: 4,
    Topic.MOCAP: 4,
    Topic.EVENT: 4,
    Topic.METRICS: 4,
    Topic.ALIVE: 4,
    Topic.HOLD: 4,
    Topic.RUN: 3,
}


def parse_key(key: str) -> KeyInfo:
    """What a concrete fleet key names; :class:`WireError` for a key outside the layout."""
    chunks = str(key).split("/")
    if len(chunks) < 3 or chunks[0] != PREFIX or not _FLEET_RE.fullmatch(chunks[1]):
        raise WireError(problem="not an unjam fleet key", topic=key)
    try:
        topic = Topic(chunks[2])
    except ValueError:
        raise WireError(problem=f"unknown topic {chunks[2]!r}", topic=key) from None
    if len(chunks) != _ARITY[topic]:
        raise WireError(problem=f"a {topic.value} key has {_ARITY[topic]} chunks", topic=key)
    fleet = chunks[1]
    if topic is Topic.RUN:
        return KeyInfo(fleet, topic, None, None)
    if topic is Topic.STATE:
        cell = (_decimal(chunks[3], key, "cell coordinate", signed=True),
                _decimal(chunks[4], key, "cell coordinate", signed=True))  # fmt: skip
        return KeyInfo(fleet, topic, _parse_id(chunks[5], key), cell)
    fleet_wide = topic in (Topic.EVENT, Topic.METRICS, Topic.HOLD)
    return KeyInfo(fleet, topic, _parse_id(chunks[3], key, fleet_wide=fleet_wide), None)


@lru_cache(maxsize=4096)
def _compile(expr: str) -> re.Pattern[str]:
    # Matched against "/" + key, so that every chunk, "**" included, owns its separator.
    parts: list[str] = []
    for chunk in expr.split("/"):
        if chunk == "**":
            parts.append("(?:/[^/]+)*")
        elif chunk == "*":
            parts.append("/[^/]+")
        else:
            parts.append("/" + "[^/]*".join(re.escape(p) for p in chunk.split("$*")))
    return re.compile("".join(parts))


def key_matches(expr: str, key: str) -> bool:
    """Whether concrete ``key`` matches key expression ``expr`` (Zenoh ``*``, ``**``, ``$*``).

    For the in-memory transport, which must not need Zenoh; Zenoh itself is the reference.
    """
    return _compile(expr).fullmatch("/" + key) is not None


__all__ = [
    "DEFAULT_FLEET",
    "FLEET_WIDE",
    "PREFIX",
    "ROUND_TRIP_EXPR",
    "Cell",
    "KeyInfo",
    "Topic",
    "alive_key",
    "all_alive_expr",
    "all_cmds_expr",
    "all_events_expr",
    "all_holds_expr",
    "all_metrics_expr",
    "all_mocap_expr",
    "all_states_expr",
    "cell_of",
    "cell_states_expr",
    "cells_within",
    "check_fleet",
    "cmd_key",
    "event_key",
    "fleet_expr",
    "hold_key",
    "key_matches",
    "metrics_key",
    "mocap_key",
    "neighbour_cell_keys",
    "older_states_expr",
    "parse_key",
    "robot_states_expr",
    "run_key",
    "state_key",
]
