"""Grid geometry of a model's cells for drawing: cell corners in longitude and latitude, and the
outline of any set of cells as polygon rings. Pure geometry of :class:`driftloc.cells.CellGrid`
(which numbers the cells and locates points in them; this module draws them).

Cells are the quadrilaterals around the ROMS rho points; a corner is the mean of the four
centres around it; every rho point's centre comes from the model's grid (stored positions, or
the grid's own fit for models without them). A set of cells is
outlined by rings along the cell edges in grid-index space (exteriors counter-clockwise, holes
clockwise), mapped to longitude and latitude only afterwards, so neighbouring regions share
their vertices exactly and no polygon overlaps another.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import numpy as np
from numpy.typing import NDArray

from driftloc.cells import CellGrid

#: direction of a directed cell edge as (d_row, d_col): east, north, west, south
_STEPS = np.array([(0, 1), (1, 0), (0, -1), (-1, 0)], dtype=np.int64)

Ring = NDArray[np.int64]  #: (k + 1, 2) closed ring of (row, col) corner indices


# ------------------------------------------------------------------------------ cell corners


def _pad_linear(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a`` with one more row and column on each side, linearly extrapolated."""
    a = np.vstack([2 * a[:1] - a[1:2], a, 2 * a[-1:] - a[-2:-1]]) if a.shape[0] > 1 else np.vstack([a, a, a])
    return (
        np.hstack([2 * a[:, :1] - a[:, 1:2], a, 2 * a[:, -1:] - a[:, -2:-1]])
        if a.shape[1] > 1
        else np.hstack([a, a, a])
    )


def corner_lonlat(grid: CellGrid) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(ny + 1, nx + 1)`` longitude and latitude of the cell corners: corner ``(r, c)`` lies
    between the centres ``(r - 1 .. r, c - 1 .. c)``."""
    corners = []
    for centres in grid.full_positions():  # (ny, nx) metres of every rho point
        p = _pad_linear(centres)
        corners.append((p[:-1, :-1] + p[:-1, 1:] + p[1:, :-1] + p[1:, 1:]) / 4.0)
    return grid.projection.inverse(corners[0], corners[1])


# ------------------------------------------------------------------------------ outlines


def _boundary_edges(mask: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Directed edges between cells in ``mask`` and cells outside it (or off the grid), the
    region on their left: start corners ``(E, 2)`` as (row, col) and directions ``(E,)``."""
    p = np.pad(mask, 1, constant_values=False)
    inside = p[1:-1, 1:-1]
    starts, dirs = [], []
    # east along the bottom, north along the right, west along the top, south along the left
    for d, (neighbour, offset) in enumerate(
        ((p[:-2, 1:-1], (0, 0)), (p[1:-1, 2:], (0, 1)), (p[2:, 1:-1], (1, 1)), (p[1:-1, :-2], (1, 0)))
    ):
        r, c = np.nonzero(inside & ~neighbour)
        starts.append(np.column_stack([r + offset[0], c + offset[1]]))
        dirs.append(np.full(r.size, d, dtype=np.int64))
    return np.concatenate(starts).astype(np.int64), np.concatenate(dirs)


def _leftmost(heading: int, free: list[int], dirs: NDArray[np.int64]) -> int:
    """Of the edges leaving a corner, the one turning most to the left of ``heading``."""
    preference = [(heading + t) % 4 for t in (1, 0, 3)]  # left, straight on, right
    return min(free, key=lambda f: preference.index(int(dirs[f])))


def _split_at_repeats(walk: list[int]) -> list[list[int]]:
    """A closed walk of vertices (the start not repeated at the end) as simple loops, cut
    wherever it passes a vertex a second time."""
    loops: list[list[int]] = []
    stack: list[int] = []
    seen: dict[int, int] = {}
    for v in walk:
        if v in seen:
            i = seen[v]
            loops.append(stack[i:])
            for u in stack[i + 1 :]:
                del seen[u]
            del stack[i + 1 :]
        else:
            seen[v] = len(stack)
            stack.append(v)
    loops.append(stack)
    return loops


def trace_rings(mask: NDArray[np.bool_]) -> list[Ring]:
    """Simple closed rings around the cells of ``mask``, the region on the left of each: the
    boundary edges chained (turning left where two cells touch only at a corner), then cut where
    a walk passes a corner twice (a hole touching the outside there becomes a hole ring)."""
    starts, dirs = _boundary_edges(mask)
    ends = starts + _STEPS[dirs]
    width = mask.shape[1] + 1
    start_key = (starts[:, 0] * width + starts[:, 1]).tolist()
    end_key = (ends[:, 0] * width + ends[:, 1]).tolist()
    outgoing: dict[int, list[int]] = defaultdict(list)
    for e, k in enumerate(start_key):
        outgoing[k].append(e)
    used = np.zeros(len(dirs), dtype=bool)
    rings: list[Ring] = []
    for first in range(len(dirs)):
        if used[first]:
            continue
        walk = [start_key[first]]
        used[first] = True
        e = first
        while True:
            free = [f for f in outgoing[end_key[e]] if not used[f]]
            if not free:
                break  # back at the start
            e = free[0] if len(free) == 1 else _leftmost(int(dirs[e]), free, dirs)
            used[e] = True
            walk.append(start_key[e])
        for loop in _split_at_repeats(walk):
            rows, cols = np.divmod(np.asarray(loop + loop[:1], dtype=np.int64), width)
            rings.append(np.column_stack([rows, cols]))
    return rings


def signed_area(ring: NDArray[np.float64] | Ring) -> float:
    """Shoelace area of a closed ring of (row, col) points; positive counter-clockwise in
    (col, row) = (x, y)."""
    y, x = ring[:, 0].astype(np.float64), ring[:, 1].astype(np.float64)
    return float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) / 2.0)


def contains(ring: Ring, point: tuple[float, float]) -> bool:
    """Whether ``point`` (row, col), not on the ring, lies inside it (even-odd rule)."""
    y, x = point
    ry, rx = ring[:-1, 0].astype(np.float64), ring[:-1, 1].astype(np.float64)
    ny, nx = ring[1:, 0].astype(np.float64), ring[1:, 1].astype(np.float64)
    crosses = (ry > y) != (ny > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        at = rx + (y - ry) * (nx - rx) / (ny - ry)
    return bool(np.count_nonzero(crosses & (x < at)) % 2)


def _inside_point(hole: Ring) -> tuple[float, float]:
    """Centre of the cell just outside the region along the hole's first edge (inside the hole)."""
    (r0, c0), (r1, c1) = hole[0], hole[1]
    dr, dc = r1 - r0, c1 - c0
    return (r0 + r1) / 2.0 - dc / 2.0, (c0 + c1) / 2.0 + dr / 2.0


def outline(mask: NDArray[np.bool_]) -> list[list[Ring]]:
    """Polygons ``[exterior, *holes]`` whose union is the cells of ``mask``, in corner-index
    space; each hole goes to the smallest exterior around it."""
    rings = trace_rings(mask)
    areas = [signed_area(r) for r in rings]
    shells = sorted((i for i, a in enumerate(areas) if a > 0), key=lambda i: areas[i])
    polygons: dict[int, list[Ring]] = {i: [rings[i]] for i in shells}
    lo = np.array([rings[i].min(axis=0) for i in shells]).reshape(-1, 2)
    hi = np.array([rings[i].max(axis=0) for i in shells]).reshape(-1, 2)
    for i, a in enumerate(areas):
        if a < 0:
            point = _inside_point(rings[i])
            around = np.flatnonzero((lo < point).all(axis=1) & (point < hi).all(axis=1))  # smallest first
            owner = next((shells[k] for k in around if contains(rings[shells[k]], point)), None)
            if owner is not None:
                polygons[owner].append(rings[i])
    return [polygons[i] for i in sorted(polygons)]


def mirrored(lon: NDArray[np.float64], lat: NDArray[np.float64]) -> bool:
    """Whether index-space counter-clockwise is clockwise on the map (a mirrored grid), for
    corner arrays from :func:`corner_lonlat`."""
    ny, nx = lon.shape
    outer = np.array([(0, 0), (0, nx - 1), (ny - 1, nx - 1), (ny - 1, 0), (0, 0)])
    return signed_area(np.column_stack([lat[outer[:, 0], outer[:, 1]], lon[outer[:, 0], outer[:, 1]]])) < 0


def multipolygon(
    mask: NDArray[np.bool_], lon: NDArray[np.float64], lat: NDArray[np.float64], flip: bool, decimals: int = 6
) -> dict[str, Any]:
    """The outline of the ``(ny, nx)`` cells of ``mask`` as a GeoJSON MultiPolygon of ``[lon,
    lat]`` rings in degrees rounded to ``decimals``; ``lon``, ``lat`` the ``(ny + 1, nx + 1)``
    corners (:func:`corner_lonlat`), ``flip`` from :func:`mirrored` (rings reversed so exteriors
    stay counter-clockwise on the map, RFC 7946)."""

    def ring_lonlat(ring: Ring) -> list[list[float]]:
        pts = np.column_stack([lon[ring[:, 0], ring[:, 1]], lat[ring[:, 0], ring[:, 1]]])
        return np.round(pts[::-1] if flip else pts, decimals).tolist()

    return {"type": "MultiPolygon", "coordinates": [[ring_lonlat(r) for r in poly] for poly in outline(mask)]}


def cells_multipolygon(grid: CellGrid, cells: NDArray[np.int64], decimals: int = 6) -> dict[str, Any]:
    """The outline of a set of water cells (ids of ``grid``) as a GeoJSON MultiPolygon."""
    mask = np.zeros(grid.shape[0] * grid.shape[1], dtype=bool)
    mask[grid.index[np.asarray(cells, dtype=np.int64)]] = True
    lon, lat = corner_lonlat(grid)
    return multipolygon(mask.reshape(grid.shape), lon, lat, mirrored(lon, lat), decimals)
