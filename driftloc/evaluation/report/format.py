"""Number and table formatting shared by the report, the docs page and the calibration grids."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

#: percentiles of :func:`stats_row`
PERCENTILES: tuple[int, ...] = (10, 25, 50, 75, 90)


def fmt(x: float, nd: int = 1) -> str:
    """``x`` with ``nd`` decimals, ``–`` for NaN or infinity."""
    return "–" if not math.isfinite(x) else f"{x:.{nd}f}"


def pct(x: float) -> str:
    """A fraction as a whole percentage (``0.25`` -> ``25 %``), ``–`` for NaN."""
    return "–" if not math.isfinite(x) else f"{100 * x:.0f} %"


def stats_row(v: NDArray[np.float64]) -> list[str]:
    """``n``, mean and the :data:`PERCENTILES` of ``(n,)`` values, formatted."""
    if v.size == 0:
        return ["0"] + ["–"] * (1 + len(PERCENTILES))
    p = np.percentile(v, PERCENTILES)
    return [str(v.size), fmt(float(np.mean(v)))] + [fmt(float(x)) for x in p]


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def slug(s: str) -> str:
    """``s`` with every character that is not a letter or digit replaced by ``_`` (file names)."""
    return "".join(ch if ch.isalnum() else "_" for ch in s)


def grid_table(
    values: NDArray[np.float64],
    r_values: Sequence[float],
    q_values: Sequence[float],
    best: tuple[float, float],
    corner: str = "",
) -> str:
    """A calibration grid ``(len(r_values), len(q_values))`` as a markdown table: rows ``r``,
    columns ``q``, the ``best`` ``(r, q)`` in bold, ``corner`` in the top-left cell."""
    rows = []
    for i, r in enumerate(r_values):
        cells = []
        for j, q in enumerate(q_values):
            v = fmt(float(values[i, j]))
            cells.append(f"**{v}**" if (r, q) == best else v)
        rows.append([f"r = {r:g}", *cells])
    return table([corner, *[f"q = {q:g}" for q in q_values]], rows)
