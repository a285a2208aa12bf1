"""The spatial cells an agent hears states in, and the one it publishes its own in.

States go to the robot's key in the cell holding it (:func:`keys.state_key`); an agent
subscribes to every cell that intersects its communication disc
(:func:`keys.cell_states_expr`), remote only (never its own states), and follows the
disc as the robot moves.
"""

from __future__ import annotations

import math

from agent.wire import keys

from .transport import Callback, Handle, Transport

CELL_SLACK_M = 0.2
"""[m] Padding of the subscribed disc, so cells are recomputed only every 10 cm of travel."""
CELL_KEEP_M = 0.3
"""[m] A subscribed cell is let go once it lies this far beyond the communication disc
(a further 10 cm beyond :data:`CELL_SLACK_M`: a robot moving along a cell boundary does
not declare and undeclare the same subscriptions). Every state from a cell kept beyond
the disc arrives only to be dropped: with 1 m cells around a 2 m disc, cells let go at
0.4 m beyond it, and only once eight more than needed had gathered, took about 27.5
cells on average along a random walk, and these take about 25.8."""


class CellSubscriptions:
    """The state subscriptions of the cells around the robot, and its state keys.

    ``robot_id`` the robot whose state keys these are; ``comm_radius`` [m] the disc to
    cover; ``cell_size`` [m] the fleet-wide side of a
    cell; ``on_state`` the callback of every cell's states.
    """

    __slots__ = ("_at", "_fleet", "_keys", "cell_size", "cells", "comm_radius", "on_state",
                 "robot_id", "transport")  # fmt: skip

    def __init__(self, transport: Transport, fleet: str, robot_id: int, comm_radius: float,
                 cell_size: float, on_state: Callback) -> None:  # fmt: skip
        self.transport = transport
        self.robot_id = robot_id
        self._fleet = fleet
        self.comm_radius = comm_radius
        self.cell_size = cell_size
        self.on_state = on_state
        self.cells: dict[keys.Cell, Handle] = {}
        self._at: tuple[float, float] | None = None
        self._keys: dict[keys.Cell, str] = {}

    def follow(self, x: float, y: float) -> None:
        """Follow the cells that intersect the communication disc around ``(x, y)``.

        The disc is padded by :data:`CELL_SLACK_M` and only recomputed after the robot
        has moved half that far, so the subscription always covers the true disc; a cell
        is let go only once it is :data:`CELL_KEEP_M` beyond the disc (hysteresis).
        """
        last = self._at
        if last is not None and math.hypot(x - last[0], y - last[1]) < 0.5 * CELL_SLACK_M:
            return
        self._at = (x, y)
        size = self.cell_size
        wanted = set(keys.cells_within(x, y, self.comm_radius + CELL_SLACK_M, size))
        if self.cells.keys() == wanted:
            return
        keep = set(keys.cells_within(x, y, self.comm_radius + CELL_KEEP_M, size))
        for cell in [c for c in self.cells if c not in keep]:
            self.cells.pop(cell).undeclare()
        for cell in wanted - self.cells.keys():
            key = keys.cell_states_expr(self._fleet, cell)
            self.cells[cell] = self.transport.subscribe(key, self.on_state, queued=True,
                                                        remote=True)  # not its own states

    def state_key(self, x: float, y: float) -> str:
        """The robot's key in the cell holding ``(x, y)``, where its state goes."""
        cell = keys.cell_of(x, y, self.cell_size)
        key = self._keys.get(cell)
        if key is None:
            key = self._keys.setdefault(cell, keys.state_key(self._fleet, cell,
                                                               self.robot_id))
        return key

    @property
    def subscribed(self) -> list[keys.Cell]:
        return sorted(self.cells)

    def close(self) -> None:
        """Let every cell go."""
        for handle in self.cells.values():
            handle.undeclare()
        self.cells.clear()
