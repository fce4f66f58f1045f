"""The water cells of a layer: numbering, geometry in metres, neighbours and point location.

Cells are the rho points a drifter may occupy (not land, not littoral, finite velocity). They are
numbered ``0..N-1`` in row-major grid order (eta, then xi), which keeps graph algorithms cache
friendly. ``index[c]`` is cell ``c``'s flat position in the ``(ny, nx)`` grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from driftloc.geo import LocalProjection

#: (d_eta, d_xi) offsets of the 9 Moore-neighbourhood slots; slot 4 is the cell itself ("idle")
NEIGHBOUR_OFFSETS: NDArray[np.int64] = np.array(
    [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 0), (0, 1), (1, -1), (1, 0), (1, 1)], dtype=np.int64
)
SELF_SLOT = 4


@dataclass(frozen=True, eq=False)
class CellGrid:
    """Geometry of the N water cells of a ``(ny, nx)`` grid.

    Attributes:
        shape: grid shape ``(ny, nx)``.
        index: ``(N,)`` int64 flat row-major grid index of each cell.
        lon, lat: ``(N,)`` float64 degrees.
        x, y: ``(N,)`` float64 metres on ``projection``'s plane.
        dx, dy: ``(N,)`` float64 cell size in metres along xi / eta.
        projection: local plane of ``x, y``.
        grid_x, grid_y: ``(ny, nx)`` float64 metres of *every* rho point (excluded ones too),
            when known (models built from a layer store them); see :meth:`full_positions`.
    """

    shape: tuple[int, int]
    index: NDArray[np.int64]
    lon: NDArray[np.float64]
    lat: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    dx: NDArray[np.float64]
    dy: NDArray[np.float64]
    projection: LocalProjection
    grid_x: NDArray[np.float64] | None = None
    grid_y: NDArray[np.float64] | None = None

    @property
    def n(self) -> int:
        """Number of water cells N."""
        return int(self.index.size)

    @cached_property
    def iy(self) -> NDArray[np.int64]:
        return self.index // self.shape[1]

    @cached_property
    def ix(self) -> NDArray[np.int64]:
        return self.index % self.shape[1]

    @cached_property
    def id_map(self) -> NDArray[np.int64]:
        """``(ny, nx)`` int64: cell id at each grid point, -1 where excluded."""
        m = np.full(self.shape[0] * self.shape[1], -1, dtype=np.int64)
        m[self.index] = np.arange(self.n, dtype=np.int64)
        return m.reshape(self.shape)

    @cached_property
    def neighbours(self) -> NDArray[np.int64]:
        """``(N, 9)`` int64: ids of the 8 Moore neighbours and the cell itself (slot 4), in
        :data:`NEIGHBOUR_OFFSETS` order; -1 where the neighbour is excluded or off the grid."""
        padded = np.pad(self.id_map, 1, constant_values=-1)
        iy = self.iy + 1
        ix = self.ix + 1
        return padded[iy[:, None] + NEIGHBOUR_OFFSETS[None, :, 0], ix[:, None] + NEIGHBOUR_OFFSETS[None, :, 1]]

    @cached_property
    def boundary(self) -> NDArray[np.bool_]:
        """``(N,)`` bool: the cell touches an excluded cell or the domain edge."""
        return (self.neighbours < 0).any(axis=1)

    @cached_property
    def area_m2(self) -> NDArray[np.float64]:
        """``(N,)`` cell areas in m^2."""
        return self.dx * self.dy

    @cached_property
    def tree(self) -> cKDTree:
        """KD-tree over cell centres in metres (nearest-cell queries on the curvilinear grid)."""
        return cKDTree(np.column_stack([self.x, self.y]))

    def nearest(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.int64]:
        """Nearest water cell to points given in metres (any shape; returns that shape)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        _, idx = self.tree.query(np.column_stack([x.ravel(), y.ravel()]), workers=-1)
        return np.asarray(idx, dtype=np.int64).reshape(x.shape)

    def locate(self, lon: ArrayLike, lat: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Nearest water cell to points in degrees, and the distance to its centre in metres."""
        x, y = self.projection.forward(lon, lat)
        d, idx = self.tree.query(np.column_stack([np.ravel(x), np.ravel(y)]), workers=-1)
        return np.asarray(idx, dtype=np.int64).reshape(np.shape(x)), np.asarray(d).reshape(np.shape(x))

    def cell_radius_m(self) -> float:
        """Typical half-diagonal of a cell in metres (median over cells)."""
        return float(np.median(np.hypot(self.dx, self.dy)) / 2.0)

    def within(self, cell: int, radius_m: float) -> NDArray[np.int64]:
        """Ids of cells whose centre lies within ``radius_m`` metres of cell ``cell``'s centre."""
        return np.sort(np.asarray(self.tree.query_ball_point([self.x[cell], self.y[cell]], radius_m), dtype=np.int64))

    def ring(self, cell: int, k: int) -> NDArray[np.int64]:
        """Ids of water cells within ``k`` grid steps (Chebyshev distance) of ``cell``."""
        iy, ix = int(self.iy[cell]), int(self.ix[cell])
        ny, nx = self.shape
        block = self.id_map[max(iy - k, 0) : min(iy + k + 1, ny), max(ix - k, 0) : min(ix + k + 1, nx)]
        return np.sort(block[block >= 0].astype(np.int64))

    def full_positions(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(ny, nx)`` x and y in metres of every rho point.

        The stored ``grid_x``/``grid_y`` when present; otherwise the water cells' own positions and,
        for excluded points, a least-squares quadratic in ``(eta, xi)`` fitted to the water cells
        (affine with fewer than 12 cells): exact for regular grids, close for smooth curvilinear ones.
        """
        if self.grid_x is not None and self.grid_y is not None:
            return self.grid_x, self.grid_y
        ny, nx = self.shape
        ii, jj = np.meshgrid(np.arange(ny, dtype=np.float64), np.arange(nx, dtype=np.float64), indexing="ij")

        def design(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
            cols = [np.ones_like(a), a, b]
            if self.n >= 12:
                cols += [a * a, a * b, b * b]
            return np.stack(cols, axis=-1)

        A = design(self.iy.astype(np.float64), self.ix.astype(np.float64))
        full = design(ii, jj)
        out = []
        for values in (self.x, self.y):
            coef, *_ = np.linalg.lstsq(A, values, rcond=None)
            f = full @ coef
            f.ravel()[self.index] = values
            out.append(f)
        return out[0], out[1]

    def full_lonlat(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(ny, nx)`` longitude and latitude (degrees) of every rho point (see :meth:`full_positions`)."""
        return self.projection.inverse(*self.full_positions())

    def to_grid(self, values: ArrayLike, fill: float = np.nan) -> NDArray[np.float64]:
        """Scatter per-cell ``(N,)`` values onto the ``(ny, nx)`` grid (``fill`` elsewhere)."""
        vals = np.asarray(values)
        out = np.full(self.shape[0] * self.shape[1], fill, dtype=np.result_type(vals.dtype, np.asarray(fill).dtype))
        out[self.index] = vals
        return out.reshape(self.shape)
