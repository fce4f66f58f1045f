"""Compass symbols and the geometry of moves between cells.

A compass log holds one reading per interval: the direction of the drifter's move during that
interval, as one of 8 sectors of 45 degrees or ``idle`` (no move). Symbols and their indices:

====  ====  ====  ====  ====  ====  ====  ====  ======
N     NE    E     SE    S     SW    W     NW    idle
0     1     2     3     4     5     6     7     8
====  ====  ====  ====  ====  ====  ====  ====  ======

Sector ``k`` (0..7) is centred on the bearing ``45 k`` degrees, measured clockwise from north, and
covers ``[45 k - 22.5, 45 k + 22.5)`` degrees. Displacements are ``(dx, dy)`` in metres, ``dx``
east and ``dy`` north (the local plane of :class:`driftloc.geo.LocalProjection`).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from driftloc.cells import CellGrid
from driftloc.errors import LogError

SYMBOLS: tuple[str, ...] = ("N", "NE", "E", "SE", "S", "SW", "W", "NW", "idle")
N_SECTORS = 8
N_SYMBOLS = 9
IDLE = 8
SYMBOL_INDEX: dict[str, int] = {s: i for i, s in enumerate(SYMBOLS)}
#: case-insensitive lookup used by the parser
_LOOKUP: dict[str, int] = {s.upper(): i for i, s in enumerate(SYMBOLS)}
_SECTOR_WIDTH = np.pi / 4.0


def bearing_deg(dx: ArrayLike, dy: ArrayLike) -> NDArray[np.float64]:
    """Bearing of displacements in degrees clockwise from north, in ``[0, 360)``.

    ``dx`` (east) and ``dy`` (north) are metres, any broadcastable shapes. A zero displacement has
    bearing 0.
    """
    dx = np.asarray(dx, dtype=np.float64)
    dy = np.asarray(dy, dtype=np.float64)
    return np.mod(np.rad2deg(np.arctan2(dx, dy)), 360.0)


def sector(dx: ArrayLike, dy: ArrayLike) -> NDArray[np.int8]:
    """Compass sector 0..7 (N, NE, ..., NW) of displacements ``(dx, dy)`` in metres.

    Vectorised over broadcastable arrays; returns int8 of the broadcast shape. Sector ``k``
    covers bearings ``[45 k - 22.5, 45 k + 22.5)`` degrees. A zero displacement gives 0 (N): use
    :func:`direction_symbol` when small moves must read ``idle``.
    """
    dx = np.asarray(dx, dtype=np.float64)
    dy = np.asarray(dy, dtype=np.float64)
    ang = np.arctan2(dx, dy)  # radians clockwise from north, in [-pi, pi]
    k = np.floor(ang / _SECTOR_WIDTH + 0.5).astype(np.int64) % N_SECTORS
    return k.astype(np.int8)


def direction_symbol(dx: ArrayLike, dy: ArrayLike, idle_below: ArrayLike = 0.0) -> NDArray[np.int8]:
    """Symbol index 0..8 of displacements: their sector, or ``idle`` (8) where the displacement
    length in metres is ``<= idle_below`` (metres, broadcastable; 0 means only exact zeros)."""
    dx = np.asarray(dx, dtype=np.float64)
    dy = np.asarray(dy, dtype=np.float64)
    out = sector(dx, dy)
    still = np.hypot(dx, dy) <= np.asarray(idle_below, dtype=np.float64)
    return np.where(still, np.int8(IDLE), out).astype(np.int8)


def move_direction(grid: CellGrid, src: ArrayLike, dst: ArrayLike) -> NDArray[np.int8]:
    """Symbol index of the move from cell ``src`` to cell ``dst`` (ids, broadcastable arrays).

    The sector of the vector between the two cell centres on the grid's local plane, or ``idle``
    (8) when ``src == dst``. Returns int8 of the broadcast shape.
    """
    s = np.asarray(src, dtype=np.int64)
    d = np.asarray(dst, dtype=np.int64)
    for name, ids in (("source", s), ("destination", d)):
        if ids.size and (ids.min() < 0 or ids.max() >= grid.n):
            raise IndexError(
                f"{name} cell ids must be in [0, {grid.n}), got range [{ids.min()}, {ids.max()}]"
            )
    out = sector(grid.x[d] - grid.x[s], grid.y[d] - grid.y[s])
    return np.where(s == d, np.int8(IDLE), out).astype(np.int8)


def symbol_index(symbol: str) -> int:
    """Index 0..8 of one symbol (case-insensitive, surrounding blanks ignored)."""
    if not isinstance(symbol, str):
        raise LogError(f"compass symbol must be a string, got {type(symbol).__name__} {symbol!r}")
    try:
        return _LOOKUP[symbol.strip().upper()]
    except KeyError:
        raise LogError(
            f"unknown compass symbol {symbol!r}; expected one of {', '.join(SYMBOLS)}"
        ) from None


def parse_compass(readings: str | Iterable[str]) -> NDArray[np.int8]:
    """Parse a compass sequence into ``(T,)`` int8 symbol indices.

    ``readings`` is a list (any iterable) of symbols or one whitespace-separated string such as
    ``"NE NE E idle SE"``. Symbols are case-insensitive. Raises :class:`~driftloc.errors.LogError`
    naming the 0-based index of the first unknown symbol. An empty sequence parses to an empty
    array (callers decide whether that is allowed).
    """
    items = readings.split() if isinstance(readings, str) else list(readings)
    out = np.empty(len(items), dtype=np.int8)
    for i, sym in enumerate(items):
        key = sym.strip().upper() if isinstance(sym, str) else None
        code = _LOOKUP.get(key) if key is not None else None
        if code is None:
            raise LogError(
                f"compass[{i}]: unknown symbol {sym!r}; expected one of {', '.join(SYMBOLS)}"
            )
        out[i] = code
    return out


def symbol_names(indices: ArrayLike) -> list[str]:
    """Canonical symbol strings of indices 0..8 (``ValueError`` naming the first bad index)."""
    idx = np.asarray(indices, dtype=np.int64).ravel()
    bad = np.flatnonzero((idx < 0) | (idx >= N_SYMBOLS))
    if bad.size:
        raise ValueError(f"symbol index at position {bad[0]} is {idx[bad[0]]}, not in 0..8")
    return [SYMBOLS[i] for i in idx]
