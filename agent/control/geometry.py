"""Planar geometry for the barrier functions: polygons, signed distances, convex pieces.

All lengths are in metres, angles in radians, poses ``[px, py, theta]`` in the world
frame. Polygons are simple (non-self-intersecting) and counter-clockwise; convex and
non-convex polygons are both supported. Signed distances are negative inside.

The hot paths work on :class:`PackedPolygons`: the edges of many polygons concatenated
into flat arrays, with the first edge of each polygon in ``offsets``, so that a distance
query over every edge of every polygon is a handful of numpy operations and per-polygon
results come from ``ufunc.reduceat`` (no Python loop over edges). Inside those paths a
2-D point is one complex number (see :func:`as_complex`), which halves the number of
numpy calls; the public functions take and return ``[..., 2]`` float arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from .types import FloatArray, Polygon

IntArray = NDArray[np.intp]
ComplexArray = NDArray[np.complex128]

TINY = 1e-12
"""Distances [m] at or below this count as zero when a direction is normalised."""

_CONVEX_TOL = 1e-12
"""Relative tolerance on the turn of consecutive edges for :func:`is_convex`."""


# --------------------------------------------------------------------------- polygons


def signed_area(vertices: FloatArray) -> float:
    """Shoelace area of ``vertices`` [V, 2] [m^2]: positive counter-clockwise."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.shape[0] < 3:
        return 0.0
    w = np.roll(v, -1, axis=0)
    return 0.5 * float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))


def polygon_area(polygon: Polygon) -> float:
    """Unsigned area of ``polygon`` [m^2]."""
    return abs(signed_area(polygon.vertices))


def make_ccw(polygon: Polygon) -> Polygon:
    """``polygon`` with counter-clockwise vertex order (reversed if it was clockwise)."""
    v = np.asarray(polygon.vertices, dtype=np.float64)
    if signed_area(v) < 0.0:
        return Polygon(vertices=np.ascontiguousarray(v[::-1]))
    return Polygon(vertices=v)


def is_convex(polygon: Polygon) -> bool:
    """Whether the counter-clockwise ``polygon`` turns left (or goes straight) everywhere."""
    v = np.asarray(polygon.vertices, dtype=np.float64)
    e = np.roll(v, -1, axis=0) - v
    f = np.roll(e, -1, axis=0)
    turn = e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]
    scale = np.linalg.norm(e, axis=1) * np.linalg.norm(f, axis=1)
    return bool(np.all(turn >= -_CONVEX_TOL * scale))


def bounding_radius(polygon: Polygon, centre: FloatArray | None = None) -> float:
    """Radius [m] of the smallest disc about ``centre`` (default: the frame origin)
    containing ``polygon``; for a body-frame footprint, the robot's bounding disc."""
    v = np.asarray(polygon.vertices, dtype=np.float64)
    if v.shape[0] == 0:
        return 0.0
    c = np.zeros(2) if centre is None else np.asarray(centre, dtype=np.float64)
    return float(np.sqrt(np.max(np.sum((v - c) ** 2, axis=1))))


# ------------------------------------------------------------- complex points


def as_complex(points: FloatArray) -> ComplexArray:
    """Points [..., 2] as complex numbers ``x + iy`` [...] (a view when contiguous).

    Internally 2-D vectors are complex so that one numpy operation does one vector
    operation: ``Re(u conj(v))`` is the dot product, ``Im(conj(u) v)`` the cross product,
    ``abs(u)`` the length and ``-1j u`` the clockwise perpendicular.
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    z: ComplexArray = p.view(np.complex128)[..., 0]
    return z


def as_xy(z: ComplexArray) -> FloatArray:
    """Complex points [...] back to ``[x, y]`` pairs [..., 2]."""
    xy: FloatArray = np.ascontiguousarray(z).view(np.float64).reshape(*z.shape, 2)
    return xy


def _place(vertices: ComplexArray, poses: FloatArray) -> ComplexArray:
    """Complex body-frame ``vertices`` [V] at each of ``poses`` [T, 3] -> [T, V]."""
    rot = np.exp(1j * poses[:, 2])
    z: ComplexArray = rot[:, None] * vertices + (poses[:, 0] + 1j * poses[:, 1])[:, None]
    return z


def place_vertices(vertices: FloatArray, poses: FloatArray) -> FloatArray:
    """Body-frame ``vertices`` [V, 2] placed at each of ``poses`` [T, 3] -> [T, V, 2]."""
    return as_xy(_place(as_complex(vertices), np.asarray(poses, dtype=np.float64)))


def place(footprint: Polygon, pose: FloatArray) -> Polygon:
    """Body-frame ``footprint`` rotated by ``pose[2]`` [rad] and moved to ``pose[:2]`` [m].

    A pose of length 2 means heading 0. Rotation keeps the vertex order (CCW stays CCW).
    """
    q = np.zeros(3)
    p = np.asarray(pose, dtype=np.float64)[:3]
    q[: p.shape[0]] = p
    return Polygon(vertices=place_vertices(footprint.vertices, q[None])[0])


# ------------------------------------------------------------------ packed polygons


@dataclass(frozen=True, slots=True)
class PackedPolygons:
    """The edges of ``G`` polygons in flat arrays (``E`` edges in all), points complex.

    Edge ``e`` runs from ``a[e]`` to ``b[e]`` (``ab = b - a``) [m]; ``a`` lists every vertex
    exactly once. ``inv_len`` [E] is ``1/|ab|`` (0 for a zero-length edge); ``ab_t`` is
    ``conj(ab)/|ab|^2``, so ``Re(d ab_t)`` is the edge parameter of a point at offset ``d``
    from ``a``; ``normal`` the unit outward normal (for CCW input; ``1`` for a zero-length
    edge); ``slope_x`` [E] ``ab_x/ab_y`` (0 for horizontal edges), for the even-odd test.
    Polygon ``g`` owns edges ``offsets[g] : offsets[g] + counts[g]``; ``owner`` [E] is the
    polygon of each edge and ``nxt`` [E] the edge after it.
    """

    a: ComplexArray
    b: ComplexArray
    ab: ComplexArray
    ab_t: ComplexArray
    normal: ComplexArray
    inv_len: FloatArray
    slope_x: FloatArray
    x0: FloatArray
    offsets: IntArray
    counts: IntArray
    owner: IntArray
    nxt: IntArray

    @property
    def count(self) -> int:
        """Number of polygons ``G``."""
        return int(self.offsets.shape[0])

    @property
    def edge_count(self) -> int:
        """Number of edges ``E``."""
        return int(self.a.shape[0])


def pack(polygons: Sequence[Polygon]) -> PackedPolygons:
    """Concatenate the edges of ``polygons`` (each with at least 3 vertices [V, 2] [m])."""
    G = len(polygons)
    counts = np.array([len(p.vertices) for p in polygons], dtype=np.intp)
    xy = np.concatenate([p.vertices for p in polygons]) if G else np.zeros((0, 2))
    a = as_complex(xy)
    ends = np.cumsum(counts)
    offsets = ends - counts
    nxt = np.arange(1, a.shape[0] + 1, dtype=np.intp)
    nxt[ends - 1] = offsets
    b = a[nxt]
    ab = b - a
    length = np.abs(ab)
    ok = length > 0.0
    inv_len = np.divide(1.0, length, out=np.zeros_like(length), where=ok)
    normal = -1j * ab * inv_len
    if not ok.all():
        normal[~ok] = 1.0
    slope_x = np.divide(ab.real, ab.imag, out=np.zeros_like(length), where=ab.imag != 0.0)
    owner = np.repeat(np.arange(G, dtype=np.intp), counts)
    return PackedPolygons(a=a, b=b, ab=ab, ab_t=ab.conj() * (inv_len * inv_len),
                          normal=normal, inv_len=inv_len, slope_x=slope_x,
                          x0=a.real - a.imag * slope_x,
                          offsets=offsets, counts=counts, owner=owner, nxt=nxt)


def _unit_interval(t: FloatArray) -> FloatArray:
    """``t`` clipped to [0, 1] in place (``np.clip`` costs twice as much on tiny arrays)."""
    np.maximum(t, 0.0, out=t)
    return np.minimum(t, 1.0, out=t)


def _as_packed(polygons: Sequence[Polygon] | PackedPolygons) -> PackedPolygons:
    return polygons if isinstance(polygons, PackedPolygons) else pack(polygons)


def segment_argmin(
    values: FloatArray, offsets: IntArray, owner: IntArray
) -> tuple[FloatArray, IntArray]:
    """Minimum of ``values`` [..., E] over each segment ``offsets[g] : offsets[g+1]`` of the
    last axis (``owner`` [E] the segment of each entry) and the global index of its first
    occurrence: ``([..., G], [..., G])``. Segments must be non-empty."""
    return _segment_best(np.minimum, values, offsets, owner)


def segment_argmax(
    values: FloatArray, offsets: IntArray, owner: IntArray
) -> tuple[FloatArray, IntArray]:
    """Like :func:`segment_argmin`, for the maximum."""
    return _segment_best(np.maximum, values, offsets, owner)


def _segment_best(
    ufunc: np.ufunc, values: FloatArray, offsets: IntArray, owner: IntArray
) -> tuple[FloatArray, IntArray]:
    best: FloatArray = ufunc.reduceat(values, offsets, axis=-1)
    index = np.arange(values.shape[-1], dtype=np.intp)
    cand = np.where(values == best[..., owner], index, values.shape[-1])
    first: IntArray = np.minimum.reduceat(cand, offsets, axis=-1)
    return best, first


# ------------------------------------------------------------- point vs polygons


def points_in_polygons(
    points: FloatArray, polygons: Sequence[Polygon] | PackedPolygons
) -> NDArray[np.bool_]:
    """Even-odd containment of ``points`` [P, 2] in each polygon -> [P, G] (non-convex ok).

    Points exactly on an edge may come out either way.
    """
    pk = _as_packed(polygons)
    z = as_complex(np.reshape(points, (-1, 2)))
    if pk.count == 0 or z.shape[0] == 0:
        return np.zeros((z.shape[0], pk.count), dtype=np.bool_)
    return _inside(z, pk)


def _inside(z: ComplexArray, pk: PackedPolygons) -> NDArray[np.bool_]:
    """Even-odd rule: a ray to ``+x`` from each of ``z`` [P] crosses an odd number of edges."""
    py = z.imag[:, None]
    straddles = (pk.a.imag > py) != (pk.b.imag > py)  # [P, E]
    crossing = straddles & (z.real[:, None] < pk.x0 + py * pk.slope_x)
    result: NDArray[np.bool_] = np.bitwise_xor.reduceat(crossing, pk.offsets, axis=1)
    return result


@dataclass(frozen=True, slots=True)
class PointDistance:
    """Signed distances of ``P`` points to ``G`` polygons.

    ``sd`` [P, G] [m], negative inside; ``diff`` [P, G, 2] point minus nearest boundary
    point [m]; ``inside`` [P, G]; ``edge`` [P, G] the global index of the nearest edge in
    the packed polygons.
    """

    sd: FloatArray
    diff: FloatArray
    inside: NDArray[np.bool_]
    edge: IntArray


def point_distances(
    points: FloatArray, polygons: Sequence[Polygon] | PackedPolygons
) -> PointDistance:
    """Signed distance of each of ``points`` [P, 2] [m] to each polygon, over all edges of
    all polygons at once (see :class:`PointDistance`)."""
    pk = _as_packed(polygons)
    z = as_complex(np.reshape(points, (-1, 2)))
    P, G = z.shape[0], pk.count
    if G == 0 or P == 0:
        return PointDistance(sd=np.zeros((P, G)), diff=np.zeros((P, G, 2)),
                             inside=np.zeros((P, G), dtype=np.bool_),
                             edge=np.zeros((P, G), dtype=np.intp))
    d = z[:, None] - pk.a  # [P, E]
    t = _unit_interval((d * pk.ab_t).real)
    diff = d - t * pk.ab
    dist, edge = segment_argmin(np.abs(diff), pk.offsets, pk.owner)
    near = diff[np.arange(P)[:, None], edge]
    inside = _inside(z, pk)
    return PointDistance(sd=np.where(inside, -dist, dist), diff=as_xy(near),
                         inside=inside, edge=edge)


def signed_distance(
    points: FloatArray, polygons: Sequence[Polygon] | PackedPolygons
) -> tuple[FloatArray, FloatArray]:
    """Signed distance ``sd`` [P, G] [m] of ``points`` [P, 2] to each polygon and its
    gradient ``grad`` [P, G, 2] (unit length).

    Outside, ``grad`` points from the nearest boundary feature (edge or vertex) to the
    point; inside, it is the outward direction from the point to the nearest boundary
    point. On the boundary itself it is the nearest edge's outward normal.
    """
    pk = _as_packed(polygons)
    pd = point_distances(points, pk)
    dist = np.abs(pd.sd)
    scale = np.where(pd.inside, -1.0, 1.0) / np.maximum(dist, TINY)
    grad = pd.diff * scale[..., None]
    on_edge = dist <= TINY
    if on_edge.any():
        grad[on_edge] = as_xy(pk.normal[pd.edge[on_edge]])
    return pd.sd, grad


# ---------------------------------------------------------- convex decomposition


def convex_pieces(polygon: Polygon) -> tuple[Polygon, ...]:
    """Convex CCW polygons whose union is ``polygon`` (itself, made CCW, when convex).

    Ear clipping followed by Hertel-Mehlhorn merging of triangles across diagonals,
    cached by vertex coordinates (footprints and static obstacles repeat every cycle).
    The returned vertex arrays are read-only.
    """
    v = np.ascontiguousarray(polygon.vertices, dtype=np.float64)
    return tuple(Polygon(vertices=p) for p in _decompose(v.tobytes(), v.shape[0]))


@lru_cache(maxsize=512)
def _decompose(key: bytes, count: int) -> tuple[FloatArray, ...]:
    v = np.frombuffer(key, dtype=np.float64).reshape(count, 2)
    v = np.ascontiguousarray(make_ccw(Polygon(vertices=v)).vertices)
    if is_convex(Polygon(vertices=v)):
        pieces = [list(range(count))]
    else:
        pieces = _merge_convex(v, _ear_clip(v))
    out = []
    for piece in pieces:
        arr = v[piece].copy()
        arr.setflags(write=False)
        out.append(arr)
    return tuple(out)


def _cross(o: FloatArray, a: FloatArray, b: FloatArray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _ear_clip(v: FloatArray) -> list[list[int]]:
    """Triangles (vertex indices, CCW) of the simple CCW polygon ``v``."""
    idx = list(range(v.shape[0]))
    triangles: list[list[int]] = []
    while len(idx) > 3:
        n = len(idx)
        best, best_turn = -1, -np.inf
        for k in range(n):
            i, j, l = idx[k - 1], idx[k], idx[(k + 1) % n]
            turn = _cross(v[i], v[j], v[l])
            if turn <= 0.0:
                continue
            tri = v[[i, j, l]]
            others = [m for m in idx if m not in (i, j, l)]
            if not others or not _any_in_triangle(v[others], tri):
                best = k
                break
            if turn > best_turn:
                best, best_turn = k, turn
        k = max(best, 0)  # degenerate input: clip something rather than loop forever
        triangles.append([idx[k - 1], idx[k], idx[(k + 1) % n]])
        del idx[k]
    triangles.append(idx)
    return triangles


def _any_in_triangle(pts: FloatArray, tri: FloatArray) -> bool:
    """Whether any of ``pts`` [P, 2] lies inside or on the CCW triangle ``tri`` [3, 2]."""
    e = np.roll(tri, -1, axis=0) - tri
    rel = pts[:, None, :] - tri[None]
    side = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
    return bool(np.any(np.all(side >= 0.0, axis=1)))


def _merge_convex(v: FloatArray, pieces: list[list[int]]) -> list[list[int]]:
    """Hertel-Mehlhorn: merge neighbouring pieces while the union stays convex."""
    merged = True
    while merged:
        merged = False
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                union = _join(pieces[i], pieces[j])
                if union is not None and is_convex(Polygon(vertices=v[union])):
                    pieces[i] = union
                    del pieces[j]
                    merged = True
                    break
            if merged:
                break
    return pieces


def _join(p: list[int], q: list[int]) -> list[int] | None:
    """The CCW union of index loops ``p`` and ``q`` across a shared edge, if they share one."""
    for k in range(len(p)):
        a, b = p[k], p[(k + 1) % len(p)]
        for m in range(len(q)):
            if q[m] == b and q[(m + 1) % len(q)] == a:
                p_rot = [p[(k + 1 + t) % len(p)] for t in range(len(p))]  # b ... a
                q_rot = [q[(m + 1 + t) % len(q)] for t in range(len(q))]  # a ... b
                return p_rot + q_rot[1:-1]
    return None


# --------------------------------------------------------- polygon vs polygons


@dataclass(frozen=True, slots=True)
class PieceSet:
    """``count`` polygons split into convex pieces, all packed in ``pieces``.

    ``piece_offsets`` [G] (first piece of each polygon) and ``piece_owner`` [pieces]
    (polygon of each piece) are ``None`` when every polygon is convex (one piece each).
    Build it once with :func:`split_convex` for static obstacles.
    """

    pieces: PackedPolygons
    count: int
    piece_offsets: IntArray | None = None
    piece_owner: IntArray | None = None


def split_convex(polygons: Sequence[Polygon]) -> PieceSet:
    """Pack ``polygons`` as convex CCW pieces; convex CCW ones stay whole."""
    pk = pack(polygons)
    if pk.count == 0:
        return PieceSet(pieces=pk, count=0)
    turn = (pk.ab.conj() * pk.ab[pk.nxt]).imag * (pk.inv_len * pk.inv_len[pk.nxt])
    concave = np.minimum.reduceat(turn, pk.offsets) < -_CONVEX_TOL
    if not concave.any():
        return PieceSet(pieces=pk, count=pk.count)
    split = [convex_pieces(p) if c else (p,) for p, c in zip(polygons, concave, strict=True)]
    counts = np.array([len(s) for s in split], dtype=np.intp)
    offsets = np.zeros(len(split), dtype=np.intp)
    np.cumsum(counts[:-1], out=offsets[1:])
    owner = np.repeat(np.arange(len(split), dtype=np.intp), counts)
    return PieceSet(pieces=pack([q for s in split for q in s]), count=len(split),
                    piece_offsets=offsets, piece_owner=owner)


def _convex_distances(A: ComplexArray, o: PackedPolygons) -> tuple[FloatArray, ComplexArray]:
    """Signed distance [T, G] between convex CCW ``A`` [T, Va] (``T`` placements, complex
    vertices) and each convex CCW polygon in ``o``, and its unit gradient with respect to
    a translation of ``A`` (complex [T, G]).

    Apart: the minimum over vertex-edge distances in both directions (exact for disjoint
    polygons); the gradient is the witness direction from the other's nearest point to
    ``A``'s. Overlapping: the separating-axis value, the largest gap along any edge normal
    of either polygon, which is minus the exact penetration depth (the shortest
    separating translation); the gradient is that axis. Both are 0 at contact.
    """
    T, Va = A.shape
    nxt = np.arange(1, Va + 1)
    nxt[-1] = 0
    ab_A = A[:, nxt] - A  # [T, Va]
    len_A = np.abs(ab_A)
    inv_A = np.divide(1.0, len_A, out=np.zeros_like(len_A), where=len_A > 0.0)
    normal_A_conj = 1j * ab_A.conj() * inv_A  # conj of the outward normal -1j ab / |ab|

    d = A[:, :, None] - o.a  # [T, Va, E]: A's vertex i minus the other's vertex e
    t1 = _unit_interval((d * o.ab_t).real)
    diff1 = d - t1 * o.ab  # A's vertex i minus its nearest point on edge e
    t2 = _unit_interval(-(d * (ab_A.conj() * (inv_A * inv_A))[..., None]).real)
    diff2 = d + t2 * ab_A[..., None]  # nearest point on A's edge i minus vertex e
    dist1 = np.abs(diff1)
    dist2 = np.abs(diff2)
    use2 = dist2 < dist1
    diff = np.where(use2, diff2, diff1)
    dist = np.where(use2, dist2, dist1)
    k = np.argmin(dist, axis=1)  # [T, E]
    sep, e_best = segment_argmin(np.min(dist, axis=1), o.offsets, o.owner)  # [T, G]
    tt = np.arange(T)[:, None]
    witness = diff[tt, k[tt, e_best], e_best]

    # Separating axes: the others' edge normals (gap = min over A's vertices) ...
    gap_o = np.min((d * o.normal.conj()).real, axis=1)  # [T, E]
    sat_o, e_sat = segment_argmax(gap_o, o.offsets, o.owner)
    # ... and A's edge normals (gap = min over each other's vertices of n_i . (o_e - A_i)).
    neg_gap_a = np.maximum.reduceat((d * normal_A_conj[..., None]).real, o.offsets, axis=2)
    i_sat = np.argmin(neg_gap_a, axis=1)  # [T, G]
    sat_a = -np.min(neg_gap_a, axis=1)
    use_a = sat_a > sat_o
    sat = np.where(use_a, sat_a, sat_o)
    sat_dir = np.where(use_a, -normal_A_conj[tt, i_sat].conj(), o.normal[e_sat])

    apart = sat > 0.0
    sd = np.where(apart, sep, sat)
    direction = np.where(apart & (sep > TINY), witness / np.maximum(sep, TINY), sat_dir)
    return sd, direction


@dataclass(frozen=True, slots=True)
class PolygonDistance:
    """Signed distances between ``T`` placements of one polygon ``A`` and ``G`` others.

    ``sd`` [T, G] [m]: the separation distance when apart, minus a penetration depth when
    overlapping. ``direction`` [T, G, 2]: the unit gradient of ``sd`` with respect to a
    translation of ``A`` (the witness direction: from the other's nearest point to
    ``A``'s when apart, the minimum-translation axis when overlapping).
    """

    sd: FloatArray
    direction: FloatArray


def polygon_distances(pieces: Sequence[FloatArray], others: PieceSet) -> PolygonDistance:
    """Signed distance between one polygon, given as convex CCW ``pieces`` each
    [T, Va_i, 2] (``T`` placements of it), and every polygon in ``others``: [T, G].

    For convex shapes this is exact both ways (separation distance; minus the
    penetration depth). For non-convex shapes it is the minimum over pairs of convex
    pieces: the exact distance when apart, and when overlapping minus the largest
    pairwise penetration depth (a lower bound on the true depth, continuous through
    contact).
    """
    T = pieces[0].shape[0] if pieces else 0
    if others.count == 0 or T == 0:
        return PolygonDistance(sd=np.zeros((T, others.count)),
                               direction=np.zeros((T, others.count, 2)))
    tt = np.arange(T)[:, None]
    sd = direction = None
    for piece in pieces:
        s, g = _convex_distances(as_complex(piece), others.pieces)
        if others.piece_offsets is not None and others.piece_owner is not None:
            s, j = segment_argmin(s, others.piece_offsets, others.piece_owner)
            g = g[tt, j]
        if sd is None or direction is None:
            sd, direction = s, g
        else:
            closer = s < sd
            sd = np.where(closer, s, sd)
            direction = np.where(closer, g, direction)
    assert sd is not None and direction is not None
    return PolygonDistance(sd=sd, direction=as_xy(direction))


def polygon_signed_distance(a: Polygon, b: Polygon) -> float:
    """Signed distance [m] between simple polygons ``a`` and ``b`` (negative: overlap)."""
    pieces = [p.vertices[None] for p in convex_pieces(a)]
    return float(polygon_distances(pieces, split_convex([b])).sd[0, 0])
