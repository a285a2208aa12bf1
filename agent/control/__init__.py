"""Deadlock-aware controller: pure math, no transport or I/O.

The public API: build a :class:`Controller` from a :class:`ControllerConfig` and call
``step(Observation) -> ControlOutput`` once per control cycle.
"""

from __future__ import annotations

from .config import ControllerConfig, PerKind, RobotBody
from .controller import Controller
from .types import (
    RISK_LABELS,
    BarrierKind,
    BarrierRows,
    ControlOutput,
    Neighbours,
    Observation,
    Obstacles,
    Polygon,
    RiskLevel,
)

__all__ = [
    "RISK_LABELS",
    "BarrierKind",
    "BarrierRows",
    "ControlOutput",
    "Controller",
    "ControllerConfig",
    "Neighbours",
    "Observation",
    "Obstacles",
    "PerKind",
    "Polygon",
    "RiskLevel",
    "RobotBody",
]
