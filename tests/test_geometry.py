"""Cell geometry for drawing (:mod:`driftloc.geometry`): outlines of any set of cells cover exactly
its cells (against matplotlib's point-in-polygon), with holes and islands, and cell corners lie
halfway between the rho points."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from matplotlib.path import Path as MplPath

from driftloc.cells import CellGrid
from driftloc.geo import LocalProjection
from driftloc.geometry import corner_lonlat, outline, signed_area
from tests.support.hypothesis_profiles import examples


def covered(polygons: list[list[np.ndarray]], points: np.ndarray) -> np.ndarray:
    """How many polygons (exterior minus holes) contain each (row, col) point."""
    count = np.zeros(len(points), dtype=int)
    for exterior, *holes in polygons:
        inside = MplPath(exterior[:, ::-1]).contains_points(points[:, ::-1])
        for hole in holes:
            inside &= ~MplPath(hole[:, ::-1]).contains_points(points[:, ::-1])
        count += inside
    return count


@settings(max_examples=examples(60), deadline=None, derandomize=True, database=None)
@given(arrays(bool, st.tuples(st.integers(1, 9), st.integers(1, 9))))
def test_outline_covers_exactly_the_cells_of_the_mask(mask):
    polygons = outline(mask)
    rows, cols = np.mgrid[0 : mask.shape[0], 0 : mask.shape[1]]
    centres = np.column_stack([rows.ravel() + 0.5, cols.ravel() + 0.5])
    np.testing.assert_array_equal(covered(polygons, centres), mask.ravel().astype(int))
    assert sum(signed_area(r) for p in polygons for r in p) == pytest.approx(mask.sum())
    for exterior, *holes in polygons:
        assert signed_area(exterior) > 0 and all(signed_area(h) < 0 for h in holes)
        for ring in (exterior, *holes):
            assert (ring[0] == ring[-1]).all()
            assert len({tuple(v) for v in ring[:-1]}) == len(ring) - 1  # simple: no vertex twice


def test_outline_of_a_ring_has_a_hole_and_an_island_inside_it():
    mask = np.ones((7, 7), dtype=bool)
    mask[1:6, 1:6] = False
    mask[3, 3] = True
    polygons = sorted(outline(mask), key=lambda p: -signed_area(p[0]))
    assert [len(p) for p in polygons] == [2, 1]
    assert signed_area(polygons[0][0]) == 49 and signed_area(polygons[0][1]) == -25


def regular_grid(water: np.ndarray) -> CellGrid:
    ny, nx = water.shape
    lat, lon = np.meshgrid(44.0 + 0.02 * np.arange(ny), -125.0 + 0.03 * np.arange(nx), indexing="ij")
    index = np.flatnonzero(water.ravel())
    proj = LocalProjection(-124.9, 44.1)
    x, y = proj.forward(lon.ravel()[index], lat.ravel()[index])
    n = index.size
    return CellGrid(
        shape=(ny, nx),
        index=index,
        lon=lon.ravel()[index],
        lat=lat.ravel()[index],
        x=x,
        y=y,
        dx=np.full(n, 2400.0),
        dy=np.full(n, 2200.0),
        projection=proj,
    )


def test_cell_corners_of_a_regular_grid_lie_halfway_between_the_centres():
    water = np.ones((8, 6), dtype=bool)
    water[:, 4:] = False  # land to the east
    water[0, 0] = False
    lon, lat = corner_lonlat(regular_grid(water))
    assert lon.shape == lat.shape == (9, 7)
    np.testing.assert_allclose(lon[0], -125.015 + 0.03 * np.arange(7), atol=1e-9)
    np.testing.assert_allclose(lat[:, 0], 43.99 + 0.02 * np.arange(9), atol=1e-9)
