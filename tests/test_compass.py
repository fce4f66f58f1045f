"""Compass symbols, sectors of displacements and move directions between cells."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driftloc.cells import CellGrid
from driftloc.compass import (
    IDLE,
    SYMBOL_INDEX,
    SYMBOLS,
    bearing_deg,
    direction_symbol,
    move_direction,
    parse_compass,
    sector,
    symbol_index,
    symbol_names,
)
from driftloc.errors import LogError
from driftloc.geo import LocalProjection
from tests.support.hypothesis_profiles import examples


def regular_grid(ny: int, nx: int, cell_m: float = 1000.0) -> CellGrid:
    """All-water regular grid, x east / y north in metres, cell ids row-major from the south."""
    iy, ix = np.divmod(np.arange(ny * nx, dtype=np.int64), nx)
    proj = LocalProjection(-124.0, 44.0)
    x = ix * cell_m
    y = iy * cell_m
    lon, lat = proj.inverse(x, y)
    return CellGrid(
        shape=(ny, nx),
        index=np.arange(ny * nx, dtype=np.int64),
        lon=lon,
        lat=lat,
        x=x.astype(float),
        y=y.astype(float),
        dx=np.full(ny * nx, cell_m),
        dy=np.full(ny * nx, cell_m),
        projection=proj,
    )


def test_symbol_table() -> None:
    assert SYMBOLS == ("N", "NE", "E", "SE", "S", "SW", "W", "NW", "idle")
    assert IDLE == 8 and SYMBOL_INDEX["idle"] == 8 and SYMBOL_INDEX["SW"] == 5


def test_sector_of_the_eight_directions() -> None:
    dx = np.array([0, 1, 1, 1, 0, -1, -1, -1], dtype=float)
    dy = np.array([1, 1, 0, -1, -1, -1, 0, 1], dtype=float)
    out = sector(dx, dy)
    assert out.dtype == np.int8
    np.testing.assert_array_equal(out, np.arange(8))
    np.testing.assert_allclose(bearing_deg(dx, dy), 45.0 * np.arange(8))


def test_sector_boundaries() -> None:
    # sector k covers [45k - 22.5, 45k + 22.5) (exact boundaries are subject to trig rounding)
    ang = np.deg2rad(np.array([22.5001, 22.4999, -22.4999, -22.5001, 337.6, 67.5001, 180.0]))
    out = sector(np.sin(ang), np.cos(ang))
    np.testing.assert_array_equal(out, [1, 0, 0, 7, 0, 2, 4])


def test_sector_broadcasts() -> None:
    out = sector(np.ones((2, 3)), np.array([1.0, 0.0, -1.0]))
    assert out.shape == (2, 3)
    np.testing.assert_array_equal(out[0], [1, 2, 3])


@settings(max_examples=examples(50), deadline=None)
@given(st.floats(0.0, 359.99), st.floats(1e-3, 1e6))
def test_sector_contains_its_bearing(angle: float, length: float) -> None:
    a = np.deg2rad(angle)
    k = int(sector(length * np.sin(a), length * np.cos(a)))
    centre = 45.0 * k
    diff = (angle - centre + 180.0) % 360.0 - 180.0
    assert -22.5 - 1e-6 <= diff < 22.5 + 1e-6


@settings(max_examples=examples(50), deadline=None)
@given(st.floats(0.0, 359.0), st.integers(1, 7))
def test_rotating_by_45_degrees_shifts_the_sector(angle: float, turns: int) -> None:
    # stay away from sector boundaries so rounding cannot flip the answer
    if abs((angle % 45.0) - 22.5) < 0.01:
        return
    a = np.deg2rad(angle)
    b = np.deg2rad(angle + 45.0 * turns)
    k0 = int(sector(np.sin(a), np.cos(a)))
    k1 = int(sector(np.sin(b), np.cos(b)))
    assert k1 == (k0 + turns) % 8


def test_direction_symbol_idle_threshold() -> None:
    out = direction_symbol([0.0, 10.0, 600.0, -600.0], [0.0, 0.0, 0.0, 0.0], idle_below=500.0)
    np.testing.assert_array_equal(out, [IDLE, IDLE, 2, 6])
    # idle_below = 0: only the zero displacement is idle
    np.testing.assert_array_equal(direction_symbol([0.0, 1e-9], [0.0, 0.0]), [IDLE, 2])


def test_move_direction_on_a_grid() -> None:
    g = regular_grid(3, 3)
    centre = 4  # (iy 1, ix 1)
    dst = np.array([7, 8, 5, 2, 1, 0, 3, 6, 4])  # N NE E SE S SW W NW self
    out = move_direction(g, np.full(9, centre), dst)
    assert out.dtype == np.int8
    np.testing.assert_array_equal(out, np.arange(9))
    assert int(move_direction(g, 0, 0)) == IDLE
    # a long move keeps its direction: two cells east and one north is E (bearing 63 deg -> NE)
    g5 = regular_grid(5, 5)
    assert SYMBOLS[int(move_direction(g5, 0, 7))] == "NE"
    assert SYMBOLS[int(move_direction(g5, 0, 3))] == "E"


def test_move_direction_rejects_bad_ids() -> None:
    g = regular_grid(2, 2)
    with pytest.raises(IndexError, match="destination"):
        move_direction(g, [0], [4])
    with pytest.raises(IndexError, match="source"):
        move_direction(g, [-1], [0])


def test_parse_list_and_string() -> None:
    a = parse_compass(["NE", "ne", " E ", "idle", "SE", "IDLE"])
    b = parse_compass("NE ne E\tidle\nSE IDLE")
    assert a.dtype == np.int8
    np.testing.assert_array_equal(a, [1, 1, 2, 8, 3, 8])
    np.testing.assert_array_equal(a, b)
    assert parse_compass([]).size == 0 and parse_compass("  ").size == 0


def test_parse_blanks_and_letters_are_ascii() -> None:
    """Blanks are ASCII whitespace (the JSON schema's class), letters ASCII in any case: Unicode
    spaces do not separate readings and look-alikes whose upper case is ASCII are refused."""
    from driftloc.compass import BLANKS, split_readings

    np.testing.assert_array_equal(parse_compass("\vN\fne\r\n e\t"), [0, 1, 2])
    assert split_readings(BLANKS + "N" + BLANKS + "E" + BLANKS) == ["N", "E"]
    for bad in ("N\u00a0E", "N\u2003E", "N\x1cE", "N\x85E"):
        with pytest.raises(LogError, match=r"compass\[0\]"):
            parse_compass(bad)
    for bad in ("\u0131dle", "\u017f", "\uff2e"):  # dotless i, long s, fullwidth N
        with pytest.raises(LogError, match=r"compass\[0\]"):
            parse_compass([bad])
        with pytest.raises(LogError, match="unknown compass symbol"):
            symbol_index(bad)
    assert symbol_index(" iDlE\t") == IDLE


def test_parse_error_names_the_index() -> None:
    with pytest.raises(LogError, match=r"compass\[2\].*'NNE'"):
        parse_compass(["N", "E", "NNE", "S"])
    with pytest.raises(LogError, match=r"compass\[1\]"):
        parse_compass("N 7 S")
    with pytest.raises(LogError, match=r"compass\[0\]"):
        parse_compass([3])  # type: ignore[list-item]


def test_symbol_index_and_names_round_trip() -> None:
    assert symbol_index("sw") == 5
    with pytest.raises(LogError, match="unknown compass symbol"):
        symbol_index("up")
    idx = np.arange(9)
    assert symbol_names(idx) == list(SYMBOLS)
    np.testing.assert_array_equal(parse_compass(symbol_names(idx)), idx)
    with pytest.raises(ValueError, match="position 1"):
        symbol_names([0, 9])
