"""Command line: ``driftloc build | analyze | localize | evaluate | plot | demo | predict``.

Errors a user can cause (bad files, bad logs, corrupt models) print one line naming the problem
and exit with status 2; progress goes to stderr, results to stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from driftloc.errors import DriftlocError, LogError


def _eprint(*args: object) -> None:
    print(*args, file=sys.stderr, flush=True)


def _progress_bar(label: str):
    """A ``progress(done, total)`` callback printing to stderr."""
    start = time.perf_counter()

    def report(done: int, total: int) -> None:
        _eprint(f"  {label}: {done}/{total} ({time.perf_counter() - start:.1f} s)")

    return report


def cmd_build(args: argparse.Namespace) -> int:
    from driftloc.build import build_model
    from driftloc.roms import expand_sources

    files = expand_sources(args.roms)
    model = build_model(
        files[0] if len(files) == 1 else files,
        depth=args.depth,
        time=args.time,
        time_mean_hours=args.time_mean,
        dt=args.dt,
        r=args.r,
        rule=args.rule,
        boundary=args.boundary,
        samples=args.samples,
        littoral=args.littoral,
        time_varying=args.time_varying,
        integrator=args.integrator,
        validity_s=args.validity_hours * 3600.0,
        edges=args.edges,
        out=args.out,
        name=args.name,
        log=_eprint,
        members=args.members,
        perturb=args.perturb,
        member_seed=args.member_seed,
        reader=args.reader,
        grid=args.grid,
        time_origin=args.time_origin,
        member=args.member,
    )
    out = {"path": str(model.path), "checksum": model.checksum, **model.groups.summary()}
    if model.metastable is not None:
        out["metastable"] = model.metastable.summary()
    if model.members is not None:
        out["members"] = model.members.summary()
    print(json.dumps(out, indent=None if args.json else 2))
    return 0


def _print_metastable(ms) -> None:  # noqa: ANN001 - driftloc.analysis.Metastable
    info = ms.info()
    kind = "coherent sets" if ms.method == "coherent" else "metastable regions"
    lam = ", ".join(f"{v:.5f}" for v in info["eigenvalues"][: ms.k + 1])
    print(
        f"  {ms.k} {kind} (k by {ms.k_rule}; leading {'singular values' if ms.method == 'coherent' else 'eigenvalues'} {lam}),"
        f" {info['transition_cells']} cells in the transition zone"
    )
    if ms.exit_cells or ms.exit_rule != "absorbing exit state":
        print(f"  leaving the domain = reaching one of {ms.exit_cells} {ms.exit_rule}")
    else:
        drain = info.get("outside_region")
        where = f"; M{drain} holds it (its water drains out of the domain)" if drain else ""
        print(f"  leaving the domain = the chain's absorbing outside state (open edges){where}")
    print(
        f"    {'region':>6} {'cells':>7} {'km2':>9} {'stay/step':>9} {'stay/day':>8} {'residence':>11} {'leave 1d':>8} {'7d':>6} {'30d':>6}"
    )
    for r in ms.regions:
        e = r.exit_probability
        print(
            f"    {'M' + str(r.id):>6} {r.cells:>7} {r.area_km2:>9.0f} {r.retention:>9.3f} {r.retention_day:>8.3f}"
            f" {r.residence_text():>11} {e['1d']:>8.1%} {e['7d']:>6.1%} {e['30d']:>6.1%}"
        )


def cmd_analyze(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from driftloc.analysis import metastable_regions
    from driftloc.analysis.metastable import MIN_CELLS
    from driftloc.model import load_model

    model = load_model(args.model)
    if model.metastable is None and model.chain.n >= MIN_CELLS:
        _eprint(f"model format {model.meta.format_version} has no metastable regions: computing them now (not saved)")
        model = replace(model, metastable=metastable_regions(model.chain, attractor=model.groups.attractor))
    summary = model.summary()
    if args.plot:
        from driftloc.plot import plot_regions

        plot_regions(
            model.chain.grid,
            model.groups,
            args.plot,
            title=f"{model.meta.name}: flow regions at {model.meta.depth:g} m, dt {model.meta.dt / 3600:g} h",
            metastable=model.metastable,
        )
        summary["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(summary))
        return 0
    meta = model.meta
    print(f"model {meta.name} ({model.path})")
    print(
        f"  depth {meta.depth:g} m, dt {meta.dt:g} s, r {meta.r:g}, rule {meta.rule} (k={meta.samples}), boundary {meta.boundary}, littoral {meta.littoral}, integrator {meta.integrator}, edges {meta.edges}"
    )
    print(
        f"  {meta.n_cells} water cells on a {meta.grid_shape[0]}x{meta.grid_shape[1]} grid, valid {meta.valid_from} .. {meta.valid_to}"
    )
    print(
        f"  {len(summary['attractors'])} attractors, {len(summary['transient_groups'])} transient groups, {summary['transient_cells']} transient cells"
    )
    leaving = summary.get("leaving")
    if leaving:
        print(
            f"  open edges: {leaving['cells_that_can_leave']} cells can leave the domain, "
            f"{leaving['cells_that_leave_surely']} surely (median "
            f"{'-' if leaving['median_exit_steps'] is None else format(leaving['median_exit_steps'], '.3g')} steps "
            f"for those more likely to leave than not), mean probability {leaving['mean_exit_probability']:.2f}"
        )
    for a in summary["attractors"]:
        print(f"    {a['label']:>10}  attractor  {a['cells']:>7} cells")
    for t in summary["transient_groups"]:
        print(f"    {t['label']:>10}  {t['kind']:<9}  {t['cells']:>7} cells")
    if model.metastable is not None:
        _print_metastable(model.metastable)
    if args.plot:
        print(f"  map written to {args.plot}")
    return 0


def cmd_localize(args: argparse.Namespace) -> int:
    """``driftloc localize``: one log as before, or several logs (files, directories of ``*.json``)
    in one process, each track written into the ``--out`` directory as ``<log name>.geojson``
    (``.nc`` with ``--format netcdf``). A log that fails is reported and the others go on; the
    exit status is then 2."""
    from driftloc.hmm import LocalizeOptions
    from driftloc.model import load_model

    try:
        options = LocalizeOptions(
            start=args.start,
            start_radius_km=args.radius_km,
            end=args.end,
            strict=args.strict,
            compass_sigma_deg=args.compass_sigma_deg,
            region_cells=True,
            validity=args.validity,
        )
    except ValueError as exc:
        _eprint(f"driftloc localize: error: {exc}")
        return 2
    logs = _log_files(args.log)
    into_dir = (
        len(logs) > 1
        or any(os.path.isdir(item) for item in args.log)
        or (args.out is not None and os.path.isdir(args.out))
    )
    if not into_dir:
        model = load_model(args.model)
        return _localize_log(args, model, options, logs[0], args.out)
    outs = _outputs_in(args.out, logs, ".nc" if args.format == "netcdf" else ".geojson")
    model = load_model(args.model)
    failed = 0
    for path, out in zip(logs, outs, strict=True):
        try:
            _localize_log(args, model, options, path, out)
        except (DriftlocError, FileNotFoundError) as exc:
            failed += 1
            message = str(exc) if path in str(exc) else f"{path}: {exc}"
            _eprint(f"driftloc localize: error: {message}")
    _eprint(f"{len(logs) - failed} of {len(logs)} logs localized, tracks in {args.out}")
    return 2 if failed else 0


def _log_files(given: Sequence[str]) -> list[str]:
    """The log files ``--log`` names: files as given, directories as their ``*.json`` files in
    name order (a directory without any is an error)."""
    files: list[str] = []
    for item in given:
        if os.path.isdir(item):
            found = sorted(str(p) for p in Path(item).glob("*.json") if p.is_file() and not p.name.startswith("."))
            if not found:
                raise LogError(f"{item}: a directory without compass logs (*.json)")
            files.extend(found)
        else:
            files.append(item)
    return files


def _outputs_in(out: str | None, logs: Sequence[str], suffix: str) -> list[str]:
    """``out/<log name><suffix>`` for each of ``logs``; ``out`` is created. Two logs of one name
    (from two directories) are refused: one track would overwrite the other."""
    if out is None:
        raise LogError("several logs need --out DIR: each track is written there as <log name>.geojson")
    if os.path.exists(out) and not os.path.isdir(out):
        raise LogError(f"--out {out} is a file: with several logs it names a directory for the tracks")
    names = [Path(log).stem + suffix for log in logs]
    seen: dict[str, str] = {}
    for log, name in zip(logs, names, strict=True):
        if name in seen:
            raise LogError(f"logs {seen[name]} and {log} would both be written to {name}: rename one")
        seen[name] = log
    os.makedirs(out, exist_ok=True)
    return [os.path.join(out, name) for name in names]


def _localize_log(args: argparse.Namespace, model, options, log_path: str, out: str | None) -> int:  # noqa: ANN001 - driftloc.model.Model, driftloc.hmm.LocalizeOptions
    """Localize the log at ``log_path`` on ``model`` with ``options`` and the command's emission;
    write its track to ``out`` (NetCDF for a .nc/.nc4 name, else GeoJSON; stdout when ``None``)."""
    from driftloc.hmm import CompassHMM, Emission, localize
    from driftloc.log import load_log

    log = load_log(log_path)
    q = args.q if args.q is not None else (model.meta.compass_q if model.meta.compass_q is not None else 0.8)
    hmm = CompassHMM(model.chain, Emission(kind=args.emission, q=q))
    if model.members is not None and model.members.k > 1:
        from driftloc.members.localize import MemberModel, localize_members

        members = MemberModel.of(model.members, first=hmm, switch=args.member_switch)
        track = localize_members(members, log, options, groups=model.groups)
    else:
        track = localize(hmm, log, options, groups=model.groups)
    for warning in track.warnings:  # the validity warning is one of them
        _eprint(f"warning: {warning}")
    if out and _is_netcdf(out):
        from driftloc.trajectory_nc import TrajectoryMetadata, write_trajectory_netcdf

        write_trajectory_netcdf(
            track,
            out,
            end_fix=log.end is not None,
            metadata=TrajectoryMetadata.from_model(
                model.meta, declination_deg=None if track.declination is None else track.declination.deg
            ),
        )
        _eprint(f"track of {track.n_points} points written to {out} (CF-1.10 trajectory NetCDF)")
    else:
        text = json.dumps(track.to_geojson(), indent=2)
        if out:
            with open(out, "w", encoding="utf-8") as f:
                f.write(text + "\n")
            _eprint(f"track of {track.n_points} points written to {out}")
        else:
            print(text)
    from driftloc.geo import format_position

    last = -1
    left_at = None if track.outside is None else track.outside.left_at
    left = "" if left_at is None else f", left the domain at {left_at}"
    _eprint(
        f"log {log.log_id}: {log.n_steps} readings -> end at {format_position(track.lat[last], track.lon[last])} "
        f"(cell {int(track.cells[last])}, region {None if track.regions is None else track.regions.final}, posterior {track.posterior[last]:.2f}, "
        f"90% region {track.credible.area_km2[last]:.0f} km2{left})"
    )
    return 0


#: ``localize --out`` suffixes (any case) that select the CF trajectory NetCDF; others give GeoJSON
NETCDF_SUFFIXES = (".nc", ".nc4")


def _is_netcdf(path: str) -> bool:
    return path.lower().endswith(NETCDF_SUFFIXES)


#: what ``driftloc build`` adds to an error about its files (files left without ``--roms``)
SEVERAL_FILES = (
    "give several ROMS files after one --roms (--roms A.nc B.nc), each after its own --roms "
    "(--roms A.nc --roms B.nc), or as a quoted glob (--roms 'dir/*.nc')"
)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors about ``--roms`` end with ``hint`` when it has one."""

    hint: str | None = None

    def error(self, message: str) -> NoReturn:
        if self.hint and "--roms" in message:
            message = f"{message}; {self.hint}"
        super().error(message)


def _perturbation(text: str):  # noqa: ANN202 - driftloc.members.Perturbation, imported lazily
    from driftloc.members import Perturbation

    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError("two numbers")
        return Perturbation(float(parts[0]), float(parts[1]))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"--perturb wants AMPLITUDE_M_S,LENGTH_KM (e.g. 0.1,35), got {text!r}: {exc}"
        ) from exc


def _forecast_options(b: argparse.ArgumentParser) -> None:
    """``--reader``, ``--grid``, ``--time-origin``, ``--member``: how the forecast files are read."""
    b.add_argument(
        "--reader",
        default=None,
        metavar="NAME",
        help="forecast layout: roms (native ROMS), croco, cf (CF gridded currents: uo/vo, water_u/water_v, "
        "eastward_sea_water_velocity, x_/y_sea_water_velocity on a grid_mapping); default: picked from the "
        "file's content (the build says which)",
    )
    b.add_argument(
        "--grid",
        default=None,
        metavar="FILE",
        help="separate grid file holding coordinates, masks, angle, pm/pn (CROCO *_grd.nc, ROMS files without coordinates)",
    )
    b.add_argument(
        "--time-origin",
        default=None,
        metavar="ISO",
        help="calendar origin of a time axis given since initialization (CROCO: units 'second'), e.g. 2016-01-01T00:00",
    )
    b.add_argument(
        "--member",
        type=int,
        default=None,
        metavar="K",
        help="ensemble member to build from (a file with an ensemble_member/realization dimension; default 0)",
    )


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``driftloc`` parser with every subcommand, or only what ``command`` needs: the plugin
    modules (:data:`PLUGINS`) are imported only for their own command or when the command is not
    known yet (``driftloc -h``, a typo), so ``driftloc localize`` does not import the evaluation,
    matplotlib or dask."""
    p = argparse.ArgumentParser(
        prog="driftloc", description="Localize underwater drifters from compass logs and ROMS currents."
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    b = sub.add_parser("build", help="build a model (cell-mapping chain + analysis) from a ROMS file")
    b.hint = SEVERAL_FILES
    b.add_argument(
        "--roms",
        required=True,
        action="extend",
        nargs="+",
        metavar="FILE",
        help="ROMS NetCDF file (history, average or forecast), or a URL: OPeNDAP (read remotely), "
        "https:// or s3:// (downloaded into DRIFTLOC_CACHE_DIR, anonymous S3). For a forecast series give several: "
        "--roms A.nc B.nc, --roms A.nc --roms B.nc, or a quoted glob --roms 'dir/*.nc'; each time "
        "is taken from the newest cycle that holds it and repeated times are dropped",
    )
    b.add_argument(
        "--depth", type=float, default=0.0, help="layer depth in metres, positive down (default 0 = surface)"
    )
    b.add_argument(
        "--time",
        default=None,
        help="ISO time of the record to use (nearest), or the start of the --time-mean window; default: first record",
    )
    b.add_argument(
        "--time-mean",
        type=float,
        default=None,
        metavar="HOURS",
        help="freeze the mean of the records over HOURS from --time (or the first record) instead of one "
        "record, e.g. 25 to remove the semi-diurnal tide from hourly snapshots",
    )
    b.add_argument(
        "--dt", type=float, default=43200.0, help="time step in seconds = compass log interval (default 43200)"
    )
    b.add_argument("--r", type=float, default=0.8, help="probability of the perfect motion (default 0.8)")
    b.add_argument(
        "--rule",
        default="sampling",
        choices=["sampling", "image", "neighbors"],
        help="uncertainty-set rule (default sampling)",
    )
    b.add_argument("--boundary", default="flow", choices=["flow", "uniform"], help="boundary-cell rule (default flow)")
    b.add_argument(
        "--samples", type=int, default=3, help="k of k x k sample points per cell (sampling rule; default 3)"
    )
    b.add_argument("--littoral", type=int, default=1, help="cells of littoral band excluded next to land (default 1)")
    b.add_argument(
        "--integrator",
        default="rk4",
        choices=["rk4", "euler"],
        help="perfect-motion image: RK4 flow map (default) or the paper's single Euler step",
    )
    b.add_argument(
        "--time-varying",
        action="store_true",
        help="one transition matrix per step of --dt from the first record (inhomogeneous chain), each integrating "
        "through the records inside the step interpolated in time; refused when the records cannot serve --dt",
    )
    b.add_argument(
        "--edges",
        default="open",
        choices=["open", "closed"],
        help="the grid's edge: open (default: water crossing it leaves the domain) or closed (snapped to the edge)",
    )
    b.add_argument(
        "--validity-hours",
        type=float,
        default=24.0,
        help="hours a frozen model's record (or time mean) stands for: the end of its valid window (default 24); "
        "a time-varying model covers exactly its steps",
    )
    b.add_argument(
        "--members",
        type=int,
        default=1,
        metavar="K",
        help="forecast-error members: the forecast's chain and K - 1 chains of perturbed currents (default 1: none)",
    )
    b.add_argument(
        "--perturb",
        type=_perturbation,
        default=None,
        metavar="AMP,LENGTH_KM",
        help="the members' perturbation: rms speed in m/s and length scale in km of a smooth divergence-free "
        "random current (e.g. 0.1,35); required with --members",
    )
    b.add_argument("--member-seed", type=int, default=0, help="seed of the members' perturbations (default 0)")
    _forecast_options(b)
    b.add_argument("--name", default=None, help="model name (default: from the file name and depth)")
    b.add_argument("--out", required=True, help="output model directory")
    b.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    b.set_defaults(func=cmd_build)

    a = sub.add_parser("analyze", help="print the attractor / transient-group / metastable-region summary of a model")
    a.add_argument("model", help="model directory")
    a.add_argument(
        "--json", action="store_true", help="one JSON object with 'attractors', 'transient_groups' and 'metastable'"
    )
    a.add_argument("--plot", default=None, help="write a PNG map of the flow regions and the metastable regions")
    a.set_defaults(func=cmd_analyze)

    lo = sub.add_parser("localize", help="most likely track of a drifter from its compass log")
    lo.add_argument("--model", required=True, help="model directory")
    lo.add_argument(
        "--log",
        required=True,
        action="extend",
        nargs="+",
        metavar="LOG",
        help="compass log (JSON); several (--log A.json B.json, or --log once per log) or a directory of *.json "
        "logs are localized in one process, each track into the --out directory",
    )
    lo.add_argument(
        "--out",
        default=None,
        help="write the track here: a CF-1.10 trajectory NetCDF for a .nc/.nc4 name, else a GeoJSON Feature "
        "(default: GeoJSON on stdout); with several logs, or when it is a directory: the directory the tracks "
        "go to, one <log name>.geojson per log",
    )
    lo.add_argument(
        "--format",
        default="geojson",
        choices=["geojson", "netcdf"],
        help="file format of the tracks written into an --out directory (default geojson; netcdf writes "
        "<log name>.nc); a single --out file takes its format from its name",
    )
    lo.add_argument(
        "--start",
        default="deterministic",
        choices=["deterministic", "neighbourhood", "uniform"],
        help="initial distribution (default deterministic: the cell of the start fix)",
    )
    lo.add_argument("--radius-km", type=float, default=None, help="neighbourhood radius in km (start neighbourhood)")
    lo.add_argument(
        "--end",
        default="fix",
        choices=["fix", "soft", "hard", "ignore"],
        help="use of the end fix (default fix: the track ends at it, within its accuracy_m)",
    )
    lo.add_argument(
        "--strict",
        action="store_true",
        help="fail (exit 2) instead of warning when the end fix is unreachable or very unlikely, or the start "
        "had to be moved to water",
    )
    lo.add_argument(
        "--compass-sigma-deg",
        type=float,
        default=None,
        help="heading noise in degrees for a heading log (default: the log's compass_sigma_deg, else 20)",
    )
    lo.add_argument("--emission", default="move", choices=["move", "flow"], help="emission model (default move)")
    lo.add_argument(
        "--q",
        type=float,
        default=None,
        help="compass accuracy: probability of the correct sector (default: the model's calibrated q, else 0.8)",
    )
    lo.add_argument(
        "--validity",
        default="hold",
        choices=["hold", "refuse"],
        help="a log running past the time the model covers: hold the last matrix and say so in the track "
        "(default), or refuse it",
    )
    lo.add_argument(
        "--member-switch",
        type=float,
        default=0.05,
        metavar="P",
        help="a model with members (build --members): the probability per step that the member is drawn afresh "
        "(default 0.05, what the evaluation found best; 0: the member persists over the log)",
    )
    lo.set_defaults(func=cmd_localize)

    if command not in sub.choices:
        for name, module in PLUGINS.items():
            if command is None or command == name or command not in PLUGINS:
                __import__(module, fromlist=["add_cli"]).add_cli(sub)
    return p


#: subcommands registered by their own modules (``add_cli(subparsers)``), by command name
PLUGINS = {
    "evaluate": "driftloc.evaluation.cli",
    "calibrate": "driftloc.evaluation.calibrate_cli",
    "demo": "driftloc.demo",
    "plot": "driftloc.plot",
    "predict": "driftloc.predict.cli",
}


def _command(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` names (its first word not starting with ``-``), if any."""
    return next((a for a in argv if not a.startswith("-")), None)


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command(argv))
    args, extra = parser.parse_known_args(argv)
    if extra:  # what parse_args refuses, saying how to give build several files when they are files
        files = args.command == "build" and not any(a.startswith("-") for a in extra)
        parser.error(f"unrecognized arguments: {' '.join(extra)}" + (f"; {SEVERAL_FILES}" if files else ""))
    try:
        return int(args.func(args))
    except DriftlocError as exc:
        _eprint(f"driftloc {args.command}: error: {exc}")
        return 2
    except FileNotFoundError as exc:
        _eprint(f"driftloc {args.command}: error: {exc}")
        return 2
    except KeyboardInterrupt:
        _eprint("interrupted")
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
