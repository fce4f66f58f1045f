"""One function that turns a forecast file (any reader's) into a saved model: read, map, analyse (classes and
metastable regions), save.

The CLI (``driftloc build``), the demo and the service's rebuild jobs all call
:func:`build_model`, so a model built by any of them is the same artifact.
"""

from __future__ import annotations

import hashlib
import os
import time as _time
from collections.abc import Callable, Sequence
from pathlib import Path

from driftloc.analysis import analyze, metastable_regions
from driftloc.analysis.metastable import MIN_CELLS
from driftloc.cellmap import build_chain
from driftloc.errors import DriftlocError
from driftloc.members import Perturbation, perturbed_members
from driftloc.model import Model, make_model, save_model
from driftloc.readers import read_layer
from driftloc.roms import TimeLike, time_mean
from driftloc.roms.remote import base_name, resolve

Log = Callable[[str], None]


def default_name(roms: str | os.PathLike[str], depth: float) -> str:
    """``<file stem>-<depth>m``, e.g. ``WCOFS_subset-0m``."""
    return f"{Path(base_name(roms)).stem}-{depth:g}m"


def build_model(
    roms: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    *,
    out: str | os.PathLike[str],
    depth: float = 0.0,
    time: TimeLike | None = None,
    dt: float = 43200.0,
    r: float = 0.8,
    rule: str = "sampling",
    boundary: str = "flow",
    samples: int = 3,
    littoral: int = 1,
    time_varying: bool = False,
    time_mean_hours: float | None = None,
    integrator: str = "rk4",
    validity_s: float = 86400.0,
    edges: str = "open",
    name: str | None = None,
    log: Log | None = None,
    reader: str | None = None,
    grid: str | os.PathLike[str] | None = None,
    time_origin: TimeLike | None = None,
    member: int | None = None,
    members: int = 1,
    perturb: Perturbation | None = None,
    member_seed: int = 0,
) -> Model:
    """Build, analyse and save the model of a ROMS file (or forecast series) at one depth.

    Args:
        roms: ROMS NetCDF file, or several: the cycles of a forecast, each time taken from the
            newest cycle that holds it (see ``driftloc.roms.series``). Each may be a URL: an
            OPeNDAP dataset, or an HTTP(S)/S3 file fetched into the cache
            (``driftloc.roms.remote``).
        out: model directory to write (replaced atomically if it exists).
        depth: layer depth in metres (positive down).
        time: record to use (nearest); ``None`` = the first record, or all for ``time_varying``;
            with ``time_mean_hours`` the start of the window.
        dt: time step in seconds (the compass interval of the logs the model serves).
        r, rule, boundary, samples, littoral: cell-mapping parameters (see ``driftloc.cellmap``).
        time_varying: one transition matrix per step of ``dt`` from the first record, each
            integrating through the records inside the step interpolated in time (see
            ``driftloc.timeline``); refused when the records cannot serve ``dt``.
        time_mean_hours: freeze the mean of the records over this many hours (from ``time``, or
            the first record) instead of one record, e.g. 25 to remove the semi-diurnal tide.
        integrator: ``"rk4"`` flow map (default) or the paper's ``"euler"`` step.
        validity_s: seconds a frozen model's field stands for after its record (the end of its
            valid window); a time-varying model covers exactly its steps.
        edges: ``"open"`` (default: water crossing the grid's edge leaves the domain) or
            ``"closed"`` (snapped to the edge, as models built before open edges).
        name: model name (default :func:`default_name`).
        log: receives one progress line per stage.
        reader: the forecast reader's name (``roms``, ``croco``, ``cf``); ``None`` picks it from
            the first file's content (:mod:`driftloc.readers`). The model's ``meta.forecast``
            records the reader, why it was chosen and the variables read.
        grid: a separate grid file (CROCO ``*_grd.nc``, ROMS files without coordinates).
        time_origin: calendar origin of a time axis "since initialization".
        member: ensemble member to build from (``None``: member 0 of an ensemble file).
        members: K forecast-error members (the model's chain and K - 1 perturbed ones,
            :func:`driftloc.members.perturbed_members`); 1: none.
        perturb: the perturbation of the members (required with ``members > 1``).
        member_seed: seed of the members' perturbations.
    """
    say = log or (lambda _msg: None)
    t0 = _time.perf_counter()

    def stage(msg: str) -> None:
        say(f"[{_time.perf_counter() - t0:6.1f} s] {msg}")

    if members < 1:
        raise DriftlocError(f"--members must be >= 1, got {members}")
    if members > 1 and perturb is None:
        raise DriftlocError("--members needs --perturb AMPLITUDE,LENGTH_KM (the forecast error of the members)")
    if time_mean_hours is not None and time_varying:
        raise DriftlocError("--time-mean freezes one averaged field; it cannot be combined with --time-varying")
    files = [os.fspath(roms)] if isinstance(roms, (str, os.PathLike)) else [os.fspath(p) for p in roms]
    stage(f"reading {files[0] if len(files) == 1 else f'{len(files)} files'} at {depth:g} m")
    layer = read_layer(
        roms,
        depth=depth,
        time=None if time_varying or time_mean_hours is not None else time,
        reader=reader,
        grid=grid,
        time_origin=time_origin,
        member=member,
    )
    forecast = forecast_record(layer.attrs, grid)
    stage(f"reader {forecast['reader']} ({forecast['reader_reason']}): {describe_forecast(forecast)}")
    stage(f"{layer.attrs.get('series', '')}; {layer.attrs.get('time_sampling', 'unknown')} records")
    if time_mean_hours is not None:
        layer = time_mean(layer, time, time_mean_hours)
        stage(
            f"mean of {layer.attrs['time_mean_records']} records from {layer.attrs['time_mean_start']} "
            f"to {layer.attrs['time_mean_end']}"
        )
    elif not time_varying and time is None:
        layer = layer.select_record(0)
    stage(f"grid {layer.shape[0]}x{layer.shape[1]}, {layer.n_records} record(s) from {layer.times[0]}")
    settings = dict(
        dt=dt,
        r=r,
        rule=rule,
        boundary=boundary,
        samples=samples,
        littoral=littoral,
        time_varying=time_varying,
        integrator=integrator,
        edges=edges,
        validity_s=validity_s,
    )
    chain = build_chain(layer, **settings, progress=(lambda done, total: stage(f"transition matrix {done}/{total}")))
    ensemble = None
    if members > 1:
        assert perturb is not None
        ensemble = perturbed_members(layer, members, perturb, seed=member_seed, base=chain, **settings)
        stage(
            f"{members} members: the forecast and {members - 1} perturbed by {perturb.amplitude:g} m/s at "
            f"{perturb.length_km:g} km"
        )
    covers = chain.covers
    stage(
        f"{chain.n} water cells, {chain.P[0].nnz} transitions, {len(chain.P)} step(s) covering "
        f"{'unknown times' if covers is None else f'{covers[0]} .. {covers[1]}'}"
        f"{f', leaving the domain from {int((chain.exit_probability(0) > 0).sum())} cells' if chain.leaks else ''}; analysing"
    )
    groups = analyze(chain.P[0], exit=chain.exit_probability(0))
    leaving = (
        ""
        if groups.exit_probability is None
        else f", {groups.leaving_summary()['cells_that_can_leave']} cells can leave"
    )
    stage(
        f"{groups.n_attractors} attractors, {len(groups.transient_groups)} transient groups{leaving}; metastable regions"
    )
    metastable = None
    if chain.n >= MIN_CELLS:
        metastable = metastable_regions(chain, attractor=groups.attractor)
        stage(
            f"{metastable.k} {'coherent sets' if metastable.method == 'coherent' else 'metastable regions'}"
            f" ({metastable.k_rule}), {int((metastable.label < 0).sum())} transition-zone cells; saving"
        )
    digests = [resolve(f).sha256 for f in files]
    model = make_model(
        chain,
        name=name or default_name(files[0], depth),
        source=",".join(base_name(f) for f in files),
        source_sha256=digests[0] if len(files) == 1 else hashlib.sha256("".join(digests).encode()).hexdigest(),
        littoral=littoral,
        groups=groups,
        source_records=int(layer.attrs.get("time_mean_records", layer.n_records)),
        metastable=metastable,
        time_sampling=layer.attrs.get("time_sampling", "unknown"),
        time_mean_window=(
            (layer.attrs["time_mean_start"], layer.attrs["time_mean_end"]) if time_mean_hours is not None else None
        ),
        forecast=forecast,
        members=ensemble,
    )
    saved = save_model(model, out)
    stage(f"model written to {saved.path} (checksum {saved.checksum[:12] if saved.checksum else '?'})")
    return saved


#: layer attributes a model's ``meta.forecast`` keeps (how the forecast was read)
FORECAST_KEYS = (
    "reader",
    "reader_reason",
    "velocity",
    "vertical",
    "grid",
    "crs",
    "land",
    "rotation",
    "member",
    "members",
    "member_dim",
)


def forecast_record(attrs: dict[str, str], grid: str | os.PathLike[str] | None = None) -> dict[str, str]:
    """What of a layer's ``attrs`` says how its forecast was read (:data:`FORECAST_KEYS`), plus the
    grid file's name when one was given."""
    out = {k: str(attrs[k]) for k in FORECAST_KEYS if k in attrs}
    out.setdefault("reader", "roms")
    out.setdefault("reader_reason", "")
    if grid is not None:
        out["grid_file"] = base_name(grid)
    return out


def describe_forecast(forecast: dict[str, str]) -> str:
    """One line: the variables read, the vertical axis, the grid and the member."""
    text = f"variables {forecast.get('velocity', '?')}, vertical {forecast.get('vertical', '?')}"
    if "grid" in forecast:
        text += f", {forecast['grid']} grid"
    if "grid_file" in forecast:
        text += f" (grid file {forecast['grid_file']})"
    if "members" in forecast:
        text += f", member {forecast.get('member')} of {forecast['members']} along {forecast.get('member_dim')!r}"
    return text
