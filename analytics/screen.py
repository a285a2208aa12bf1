"""Exact answers from fast estimates: ``np.hypot`` only where its last bits can matter.

``np.hypot`` is correctly scaled but slow (one libm call per element, several times
the cost of ``sqrt(dx * dx + dy * dy)``, which numpy vectorises). The two differ by a
few units in the last place for finite values not near overflow. The metrics that need
the *smallest* of many lengths, or only whether a length is under a threshold, compute
the fast estimate (:func:`norm_estimate`) everywhere and ``np.hypot`` only for the
elements whose estimate lies within :data:`SCREEN` (relative) of the answer; every
other element is decided by a margin a million times the rounding. The result has the
same bits as computing ``np.hypot`` everywhere. Elements whose estimate is not finite
are always recomputed.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

SCREEN = 1e-9
"""Relative margin of a screened answer: about a million times the rounding by which
``norm_estimate(dx, dy)`` and ``np.hypot(dx, dy)`` can differ."""


def norm_estimate(dx: FloatArray, dy: FloatArray) -> FloatArray:
    """``sqrt(dx^2 + dy^2)``: within a few units in the last place of ``np.hypot(dx, dy)``
    (but for values near overflow or underflow)."""
    out: FloatArray = np.multiply(dx, dx)
    out += dy * dy
    return np.sqrt(out, out=out)


def unsure(estimate: FloatArray, limit: float) -> NDArray[np.bool_]:
    """Where comparing ``estimate`` with ``limit`` may not tell the exact value's side
    of it: within :data:`SCREEN` of ``limit`` (relative), or not finite."""
    margin = SCREEN * (1e-300 + abs(limit) + np.abs(estimate))
    result: NDArray[np.bool_] = ~(np.abs(estimate - limit) > margin)
    return result
