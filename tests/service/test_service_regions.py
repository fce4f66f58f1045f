"""A model's regions as GeoJSON: ``GET /models/{id}/regions`` and the geometry of
``service.regions`` (cell corners, region outlines)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from matplotlib.path import Path as MplPath

from driftloc.cells import CellGrid
from driftloc.geo import LocalProjection
from service.gridgeometry import corner_lonlat, outline, signed_area


def covered(polygons: list[list[np.ndarray]], points: np.ndarray) -> np.ndarray:
    """How many polygons (exterior minus holes) contain each (row, col) point."""
    count = np.zeros(len(points), dtype=int)
    for exterior, *holes in polygons:
        inside = MplPath(exterior[:, ::-1]).contains_points(points[:, ::-1])
        for hole in holes:
            inside &= ~MplPath(hole[:, ::-1]).contains_points(points[:, ::-1])
        count += inside
    return count


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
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


# ------------------------------------------------------------------------------ over HTTP


@pytest.mark.anyio
async def test_regions_are_the_models_groups_as_polygons_around_their_cells(client, sample_model):
    mid = sample_model.meta.model_id
    r = await client.get(f"/models/{mid}/regions")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/geo+json")
    assert r.headers["etag"] == f'"{sample_model.checksum}"'
    doc = r.json()
    assert doc["type"] == "FeatureCollection" and doc["model_id"] == mid
    grid, groups = sample_model.chain.grid, sample_model.groups
    summary = groups.summary()
    labels = [a["label"] for a in summary["attractors"]] + [t["label"] for t in summary["transient_groups"]]
    features = {f["properties"]["label"]: f for f in doc["features"]}
    assert list(features) == [*labels, "excluded"]
    assert doc["attractors"] == [a["label"] for a in summary["attractors"]]
    assert sum(f["properties"]["cells"] for f in doc["features"]) == grid.shape[0] * grid.shape[1]
    assert features["excluded"]["properties"]["cells"] == grid.shape[0] * grid.shape[1] - grid.n

    cell_labels = np.array([groups.label_of(c) for c in range(grid.n)])
    centres = np.column_stack([grid.lon, grid.lat])
    for label, feature in features.items():
        props = feature["properties"]
        assert feature["geometry"]["type"] == "MultiPolygon"
        inside = np.zeros(grid.n, dtype=int)
        for exterior, *holes in feature["geometry"]["coordinates"]:
            ext = np.asarray(exterior)
            assert signed_area(ext[:, ::-1]) > 0  # counter-clockwise on the map (RFC 7946)
            hit = MplPath(ext).contains_points(centres)
            for hole in holes:
                hit &= ~MplPath(np.asarray(hole)).contains_points(centres)
            inside += hit
        if label == "excluded":
            assert not inside.any()  # no water cell centre on land
            continue
        own = cell_labels == label
        np.testing.assert_array_equal(inside, own.astype(int))
        assert props["cells"] == int(own.sum())
        mean = np.asarray(groups.absorption[np.flatnonzero(own)].mean(axis=0)).ravel()
        assert list(props["absorption"].values()) == pytest.approx(mean.tolist(), abs=1e-6)


@pytest.mark.anyio
async def test_regions_of_an_unknown_model_are_404(client):
    r = await client.get("/models/no-such-model/regions")
    assert r.status_code == 404
    assert r.headers["content-type"].startswith("application/problem+json")


@pytest.mark.anyio
async def test_cells_are_the_grid_quadrilaterals_with_their_absorption(client, sample_model):
    r = await client.get(f"/models/{sample_model.meta.model_id}/cells")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/geo+json")
    doc = r.json()
    grid, groups = sample_model.chain.grid, sample_model.groups
    assert [f["id"] for f in doc["features"]] == list(range(grid.n))
    dense = groups.absorption.toarray()
    for cell in (0, grid.n // 2, grid.n - 1):
        feature = doc["features"][cell]
        ring = np.asarray(feature["geometry"]["coordinates"][0])
        assert ring.shape == (5, 2) and (ring[0] == ring[-1]).all()
        assert signed_area(ring[:, ::-1]) > 0
        assert MplPath(ring).contains_point((grid.lon[cell], grid.lat[cell]))
        props = feature["properties"]
        assert props["label"] == groups.label_of(cell) and props["kind"] == groups.kind_of(cell)
        expected = {f"B_{a + 1}": p for a, p in enumerate(dense[cell]) if p > 0}
        assert props["absorption"] == pytest.approx(expected, abs=1e-6)
    r = await client.get("/models/no-such-model/cells")
    assert r.status_code == 404
