"""The PNG map of a prediction: the probability at the last time over the coast (the model's
exclusion mask in tan, as :mod:`driftloc.plot`), and per time the 90 % region (solid outline),
the 50 % region (dashed), the most likely cell (dot) and the mean (cross); the start as a star."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

from driftloc.cells import CellGrid  # noqa: E402
from driftloc.plot import LAND_RGB  # noqa: E402
from driftloc.predict.summary import Forecast  # noqa: E402
from driftloc.timeline import iso  # noqa: E402

_COLOURS = plt.get_cmap("viridis")


def plot_forecast(grid: CellGrid, forecast: Forecast, path: str | os.PathLike[str], title: str = "") -> str:
    """Write the PNG map of ``forecast`` (regions with polygons) on ``grid``; returns the path."""
    lon, lat = grid.full_lonlat()
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    ax.set_facecolor(LAND_RGB)
    last = forecast.predictions[-1]
    prob = np.ma.masked_less_equal(grid.to_grid(last.probability, fill=0.0), 0.0)
    grid_water = np.ma.masked_invalid(grid.to_grid(np.zeros(grid.n)))
    ax.pcolormesh(lon, lat, grid_water, cmap="Greys", vmin=0, vmax=8, shading="nearest")
    if prob.count():
        top = float(prob.max())
        mesh = ax.pcolormesh(
            lon, lat, prob, cmap="Blues", norm=LogNorm(vmin=max(top * 1e-4, 1e-300), vmax=top), shading="nearest"
        )
        plt.colorbar(mesh, ax=ax, shrink=0.7, label=f"probability per cell at {iso(last.time)}")
    n = len(forecast.predictions)
    for i, p in enumerate(forecast.predictions):
        colour = _COLOURS(0.9 * i / max(n - 1, 1))
        label = f"{iso(p.time)}: 90 % {p.region(0.9).area_km2:.0f} km2" + (
            f", left {p.outside:.0%}" if p.outside >= 0.005 else ""
        )
        for r, style in ((p.region(0.9), "-"), (p.region(0.5), "--")):
            for polygon in (r.polygon or {}).get("coordinates", []):
                for ring in polygon:
                    xy = np.asarray(ring)
                    ax.plot(xy[:, 0], xy[:, 1], style, color=colour, lw=1.4, label=label)
                    label = None  # one legend entry per time
        if p.most_likely_lon is not None:
            ax.plot(p.most_likely_lon, p.most_likely_lat, "o", color=colour, ms=5, mec="k", mew=0.5)
        if p.mean_lon is not None:
            ax.plot(p.mean_lon, p.mean_lat, "x", color=colour, ms=6, mew=1.5)
    start = forecast.start
    if start.get("lon") is not None:
        ax.plot(start["lon"], start["lat"], "*", color="tab:red", ms=12, mec="k", label=f"start {start['time']}")
    ax.set_aspect(1.0 / np.cos(np.deg2rad(np.mean(grid.lat))))
    ax.set_xlabel("longitude (degrees east)")
    ax.set_ylabel("latitude (degrees north)")
    ax.set_title(title or "Predicted position: 90 % (solid) and 50 % (dashed) regions, most likely (o), mean (x)")
    ax.legend(loc="lower left", fontsize=7, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return str(path)
