"""``driftloc predict``: where a drifter will be, from its last fix or a localized track.

``driftloc predict --model M --from LAT,LON,TIME [--accuracy-m A] --at TIME [--at TIME ...]``
(or ``--track track.geojson``) prints the JSON summaries (:meth:`Forecast.to_dict`) and writes
the GeoJSON (``--geojson``) and the PNG map (``--plot``) when asked.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from driftloc.errors import LogError


def parse_fix(text: str) -> tuple[float, float, str]:
    """``LAT,LON,TIME`` (degrees, ISO 8601) as ``(lat, lon, time)``.

    Raises:
        LogError: not three comma-separated fields, or the coordinates are not numbers.
    """
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise LogError(f"--from must be LAT,LON,TIME (e.g. 45.1,-124.3,2024-10-17T01:00:00Z), got {text!r}")
    try:
        lat, lon = float(parts[0]), float(parts[1])
    except ValueError:
        raise LogError(
            f"--from: latitude and longitude must be numbers in degrees, got {parts[0]!r}, {parts[1]!r}"
        ) from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise LogError(f"--from: latitude must be in [-90, 90] and longitude in [-180, 180], got {lat}, {lon}")
    return lat, lon, parts[2]


def _start(args: argparse.Namespace, model: Any):  # noqa: ANN202 - driftloc.predict.Start
    from driftloc.predict import fix_start, track_start

    if args.track:
        with open(args.track, encoding="utf-8") as f:
            try:
                doc = json.load(f)
            except json.JSONDecodeError as exc:
                raise LogError(f"{args.track}: not JSON ({exc})") from None
        return track_start(doc, model.chain.n)
    lat, lon, when = parse_fix(args.from_fix)
    return fix_start(model.chain, lat, lon, when, accuracy_m=args.accuracy_m)


def cmd_predict(args: argparse.Namespace) -> int:
    from driftloc.model import load_model
    from driftloc.predict import predict_model

    model = load_model(args.model)
    start = _start(args, model)
    forecast = predict_model(model, start, args.at, validity=args.validity)
    for warning in forecast.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if args.geojson:
        with open(args.geojson, "w", encoding="utf-8") as f:
            json.dump(forecast.to_geojson(), f)
            f.write("\n")
        print(f"regions written to {args.geojson}", file=sys.stderr)
    if args.plot:
        from driftloc.predict.plot import plot_forecast

        plot_forecast(model.chain.grid, forecast, args.plot, title=args.title or "")
        print(f"map written to {args.plot}", file=sys.stderr)
    doc = forecast.to_dict(cells=args.cells, probabilities=args.probabilities)
    print(json.dumps(doc, indent=None if args.json else 2))
    for p in forecast.predictions:
        r90 = p.region(0.9)
        where = (
            "all mass has left the domain"
            if p.most_likely_lon is None
            else f"most likely {p.most_likely_lat:.4f} N {p.most_likely_lon:.4f} E (p {p.most_likely_probability:.3f})"
        )
        print(
            f"{forecast.start['time']} -> {p.to_dict(cells=False)['time']}: {where}, 90 % region {r90.area_km2:.0f} km2, "
            f"left the domain {p.outside:.1%}"
            + ("" if p.metastable is None or p.metastable.region is None else f", region M{p.metastable.region}"),
            file=sys.stderr,
        )
    return 0


def add_cli(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``driftloc predict``."""
    p = sub.add_parser("predict", help="predicted position (regions, most likely cell) from a fix or a track")
    p.add_argument("--model", required=True, help="model directory")
    start = p.add_mutually_exclusive_group(required=True)
    start.add_argument(
        "--from", dest="from_fix", metavar="LAT,LON,TIME", help="the last fix: degrees and ISO 8601 time (UTC)"
    )
    start.add_argument(
        "--track",
        default=None,
        help="a localized track (GeoJSON from driftloc localize): start from its last point's 90 %% region",
    )
    p.add_argument(
        "--accuracy-m", type=float, default=None, help="accuracy of the --from fix in metres (default half a cell)"
    )
    p.add_argument(
        "--at", required=True, action="append", metavar="TIME", help="ISO 8601 time to predict at (repeat for several)"
    )
    p.add_argument(
        "--validity",
        default="hold",
        choices=["hold", "refuse"],
        help="a time past the model's forecast: hold its last matrix and warn (default), or refuse",
    )
    p.add_argument("--geojson", default=None, help="write the regions and positions as a GeoJSON FeatureCollection")
    p.add_argument("--plot", default=None, help="write a PNG map of the regions over the coast")
    p.add_argument("--title", default=None, help="title of the map")
    p.add_argument("--cells", action="store_true", help="list the regions' cell ids in the JSON")
    p.add_argument(
        "--probabilities",
        action="store_true",
        help="add each time's probability map to the JSON (cell ids and probabilities of the cells with any)",
    )
    p.add_argument("--json", action="store_true", help="print the JSON on one line")
    p.set_defaults(func=cmd_predict)
