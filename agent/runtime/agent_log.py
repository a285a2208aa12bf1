"""An agent's own records: its MCAP log (``unjam agent --log``) of what it received and
published, and its stats file (``--stats-out``) of its last statistics."""

from __future__ import annotations

import json
import os
from typing import Any

from agent.wire.mcap_log import LogWriter
from agent.wire.messages import Message, MocapPose
from agent.wire.scene import LogScene


class AgentLog:
    """``log_path`` the MCAP log or ``None``; ``stats_path`` the stats file or ``None``."""

    __slots__ = ("_last_pose_seq", "_writer", "stats_path")

    def __init__(self, robot_id: int, log_path: str | None, stats_path: str | None,
                 scene: LogScene) -> None:  # fmt: skip
        self._writer = LogWriter(log_path, source="agent", robot_id=robot_id,
                                 scene=scene) if log_path else None  # fmt: skip
        self.stats_path = stats_path
        self._last_pose_seq = -1

    def write(self, message: Message, log_time_ns: int, data: bytes | None = None) -> None:
        """One message (``data`` its encoding, if at hand), when there is a log."""
        if self._writer is not None:
            self._writer.write(message, log_time_ns=log_time_ns, data=data)

    def write_pose(self, pose: MocapPose, arrived_ns: int) -> None:
        """The own pose a cycle used, once per pose."""
        if self._writer is not None and pose.seq != self._last_pose_seq:
            self._writer.write(pose, log_time_ns=arrived_ns)
            self._last_pose_seq = pose.seq

    def write_stats(self, robot_id: int, values: dict[str, Any]) -> None:
        """``values`` as JSON ``{"robot_id", "values"}`` in the stats file (written whole
        or not at all: to a temporary file, then renamed)."""
        if self.stats_path is None:
            return
        path = self.stats_path
        tmp = f"{path}.{os.getpid()}.tmp"
        try:
            with open(tmp, "w", encoding="utf-8") as out:
                json.dump({"robot_id": robot_id, "values": values}, out)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):  # the write failed half-way: leave nothing behind
                os.unlink(tmp)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
