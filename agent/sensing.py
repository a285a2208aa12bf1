"""Who senses what: the range rules shared by the batch runner and the fleet runtime.

- A robot senses another robot when their bounding discs are at most its sensing
  radius ``R_s`` apart: centre distance ``<= R_s + r_i + r_j``.
- A robot senses an obstacle when the obstacle's surface is at most ``R_s`` from the
  robot's bounding disc: ``|p - c| - r_c - r_i <= R_s`` for a circle, the signed
  distance of the centre minus ``r_i`` for a polygon.
- The workspace bounds are always known.

Functions take arrays over ``N`` robots so one call serves a whole fleet (batch) or a
single robot (an agent process, ``N = 1``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from agent.control.types import Obstacles
from agent.scenario import geometry

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def neighbour_mask(positions: FloatArray, radii: FloatArray,
                   sensing_radii: FloatArray) -> BoolArray:
    """[N, N]: whether robot ``i`` (row) senses robot ``j``; never itself.

    ``positions`` [N, 2] [m]; ``radii`` [N] bounding-disc radii [m]; ``sensing_radii``
    [N] [m].
    """
    diff = positions[:, None, :] - positions[None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    near: BoolArray = dist <= sensing_radii[:, None] + radii[:, None] + radii[None, :]
    np.fill_diagonal(near, False)
    return near


def sensed_obstacles(positions: FloatArray, radii: FloatArray, sensing_radii: FloatArray,
                     obstacles: Obstacles) -> list[Obstacles]:
    """The part of ``obstacles`` each of ``N`` robots senses (bounds always included)."""
    P, r, Rs = positions, radii, sensing_radii
    C = obstacles.circles
    if C.shape[0]:
        dc = np.hypot(P[:, None, 0] - C[None, :, 0], P[:, None, 1] - C[None, :, 1])
        sees_circle = dc - C[None, :, 2] - r[:, None] <= Rs[:, None]
    else:
        sees_circle = np.zeros((len(P), 0), dtype=bool)
    polygons = obstacles.polygons
    if polygons:
        sd = np.stack([geometry.signed_distance(P, p.vertices) for p in polygons], axis=1)
        sees_polygon = sd - r[:, None] <= Rs[:, None]
    else:
        sees_polygon = np.zeros((len(P), 0), dtype=bool)
    return [
        Obstacles(
            circles=C[sees_circle[i]],
            polygons=tuple(p for p, s in zip(polygons, sees_polygon[i], strict=True) if s),
            bounds=obstacles.bounds,
        )
        for i in range(len(P))
    ]
