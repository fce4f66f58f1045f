"""The background subcommands of ``driftloc-service``: ``gateway``, ``forward``, ``worker``, ``rebuild``
and ``calibrate``.
Heavy imports (zenoh, Dask, the science core) happen when a command runs, so
``driftloc-service serve`` does not pay for them."""

from __future__ import annotations

import argparse
import json
import logging
import re
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from service.cli.bootstrap import bootstrap
from service.settings import Settings, get_settings

if TYPE_CHECKING:
    from service.jobs.rebuild import Builder
    from service.jobs.worker import Worker
    from service.services import Services

log = logging.getLogger("service.commands")

_DURATION = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*(s|m|h|d)?\s*$", re.IGNORECASE)
_UNIT_S = {"s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0}


def parse_duration(text: str) -> float:
    """``90``, ``90s``, ``15m``, ``1h``, ``1.5d`` as seconds (>= 0)."""
    m = _DURATION.match(text)
    if m is None:
        raise argparse.ArgumentTypeError(f"{text!r} is not a duration such as 90s, 15m, 1h or 1d")
    return float(m.group(1)) * _UNIT_S[(m.group(2) or "s").lower()]


def _comma_floats(text: str) -> list[float]:
    """``0.4,0.8`` as ``[0.4, 0.8]``; ``[]`` for text that is not such a list."""
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        return []


def parse_depths(text: str) -> list[float]:
    depths = _comma_floats(text)
    if not depths or any(not (0 <= d <= 11_000) for d in depths):
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of depths in metres, e.g. 10,50")
    return depths


def parse_numbers(text: str) -> list[float]:
    """``0.4,0.8`` as ``[0.4, 0.8]`` (the request's schema checks their range)."""
    values = _comma_floats(text)
    if not values:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers, e.g. 0.4,0.8")
    return values


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return stop


# ------------------------------------------------------------------------------------- gateway


def cmd_gateway(args: argparse.Namespace) -> int:
    from service.gateway.server import run_gateway, zenoh_options

    settings = get_settings()
    if args.id:
        settings = settings.model_copy(update={"gateway_id": args.id})
    bootstrap(settings)
    options = zenoh_options(settings)
    overrides = {k: v for k, v in (("mode", args.mode), ("connect", args.connect), ("listen", args.listen)) if v}
    if overrides:
        from dataclasses import replace

        options = replace(options, **overrides)
    run_gateway(settings, _stop_on_signals(), options=options)
    return 0


# ------------------------------------------------------------------------------------- forward


def cmd_forward(args: argparse.Namespace) -> int:
    from service.forwarding.runner import run_forwarder

    settings = get_settings()
    bootstrap(settings)
    try:
        run_forwarder(settings, _stop_on_signals(), once=args.once)
    except ValueError as exc:  # a bad forwarding configuration
        print(f"driftloc-service forward: {exc}", file=sys.stderr)
        return 2
    return 0


# ------------------------------------------------------------------------------------- jobs


def _builder(args: argparse.Namespace, settings: Settings) -> Builder:
    from service.jobs.rebuild import make_builder

    return make_builder(args.dask_scheduler or settings.dask_scheduler, args.dask_workers or settings.dask_workers)


def _worker(services: Services, builder: Builder) -> Worker:
    from service.jobs import calibrate, rebuild
    from service.jobs.queue import QueueOptions
    from service.jobs.worker import Worker

    settings = services.settings
    return Worker(
        services.sessions,
        {rebuild.KIND: rebuild.RebuildJob(services, builder), calibrate.KIND: calibrate.CalibrateJob(services)},
        options=QueueOptions(lease_s=settings.job_lease_s),
        poll_s=settings.job_poll_s,
    )


def _print_job(services: Services, job_id: int) -> str:
    from service.jobs.queue import get_job
    from service.jobs.schemas import JobOut

    with services.sessions() as session:
        out = JobOut.from_row(get_job(session, job_id))
    print(out.model_dump_json(indent=2))
    return out.state


def cmd_worker(args: argparse.Namespace) -> int:
    from service.services import make_services

    settings = get_settings()
    bootstrap(settings)
    services = make_services(settings)
    builder = _builder(args, settings)
    try:
        worker = _worker(services, builder)
        if args.drain:
            log.info("ran %d job(s)", worker.drain())
        else:
            worker.run(_stop_on_signals())
    finally:
        builder.close()
        services.engine.dispose()
    return 0


def _grid_arg(grid: str | None) -> str | None:
    """``--grid`` as the jobs take it: a URL as given, a path made absolute."""
    if grid is None or "://" in grid:
        return grid
    return str(Path(grid).expanduser().resolve())


def cmd_rebuild(args: argparse.Namespace) -> int:
    from service.jobs.rebuild import ForecastReading, queue
    from service.jobs.schemas import RebuildRequest
    from service.jobs.watch import Watcher
    from service.services import make_services

    settings = get_settings()
    bootstrap(settings)
    services = make_services(settings)
    builder = _builder(args, settings)
    depths = args.depths or settings.rebuild_depths
    dt = args.dt or settings.rebuild_dt_s
    validity_s = settings.rebuild_validity_s if args.validity is None else args.validity
    try:
        worker = _worker(services, builder)
        if args.watch:
            watcher = Watcher(
                services.sessions,
                args.watch,
                series=args.series,
                lookback_days=None if args.lookback_days < 0 else args.lookback_days,
                match=args.match,
                depths=depths,
                dt=dt,
                validity_s=validity_s,
                max_attempts=settings.job_max_attempts,
                settle_s=args.settle,
                reading=ForecastReading(reader=args.reader, grid=_grid_arg(args.grid), time_origin=args.time_origin),
            )
            work = None if args.queue_only else worker.drain
            if args.once:
                jobs = watcher.scan()
                if work is not None:
                    work()
                print(json.dumps({"queued": [j.id for j in jobs]}))
            else:
                watcher.run(args.every, _stop_on_signals(), after_scan=work)
            return 0
        request = RebuildRequest(
            roms=str(Path(args.roms).resolve()),
            depths=depths,
            dt=dt,
            validity_s=validity_s,
            reader=args.reader,
            grid=_grid_arg(args.grid),
            time_origin=args.time_origin,
        )
        return _queue_and_run(
            services,
            worker,
            args.queue_only,
            lambda session, claimed_by: queue(session, settings, request, claimed_by=claimed_by, confine=False),
        )
    finally:
        builder.close()
        services.engine.dispose()


def _queue_and_run(
    services: Services, worker: Worker, queue_only: bool, queue_job: Callable[[Any, str | None], Any]
) -> int:
    """Queue a job with ``queue_job(session, claimed_by)`` and, unless ``queue_only``, run it here
    claimed by ``worker``; print the job. Exit code 0 when queued only or done, 1 otherwise (a
    refused request is one line on stderr)."""
    from service.errors import ServiceError

    with services.sessions() as session:
        try:
            job = queue_job(session, None if queue_only else worker.worker_id)
        except ServiceError as exc:
            print(f"driftloc-service: {exc.detail}", file=sys.stderr)
            return 1
        if not queue_only:
            worker.run_claimed(session, job)
    state = _print_job(services, job.id)
    return 0 if queue_only or state == "done" else 1


def cmd_calibrate(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from service.jobs.calibrate import queue
    from service.jobs.rebuild import make_builder
    from service.jobs.schemas import CalibrateRequest
    from service.services import make_services

    try:
        request = CalibrateRequest(r_values=args.r, q_values=args.q, holdout=args.holdout, seed=args.seed)
    except ValidationError as exc:
        flags = {"r_values": "--r", "q_values": "--q", "holdout": "--holdout", "seed": "--seed"}
        problems = "; ".join(f"{flags.get(str(e['loc'][0]), e['loc'][0])}: {e['msg']}" for e in exc.errors())
        print(f"driftloc-service calibrate: {problems}", file=sys.stderr)
        return 2
    settings = get_settings()
    bootstrap(settings)
    services = make_services(settings)
    builder = make_builder("inline")  # a calibration builds no model on Dask
    try:
        worker = _worker(services, builder)
        roms = [str(Path(p).resolve()) for p in args.roms] if args.roms else None
        return _queue_and_run(
            services,
            worker,
            args.queue_only,
            lambda session, claimed_by: queue(
                session, settings, services.registry, args.model, request, roms=roms, claimed_by=claimed_by
            ),
        )
    finally:
        builder.close()
        services.engine.dispose()


# ------------------------------------------------------------------------------------- parsers


def _dask_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--dask-scheduler",
        metavar="ADDRESS",
        help="tcp://HOST:PORT of a running Dask scheduler for the builds; 'threads' or 'inline' to "
        "build in this process (default DRIFTLOC_DASK_SCHEDULER, else a LocalCluster)",
    )
    p.add_argument("--dask-workers", type=int, metavar="N", help="LocalCluster worker processes")


def add_background_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the gateway, forward, worker, rebuild and calibrate subcommands to ``driftloc-service``."""
    g = sub.add_parser("gateway", help="serve log uploads over zenoh (queryable, put, track publisher)")
    g.add_argument("--mode", choices=["peer", "client", "router"], help="zenoh mode (default DRIFTLOC_ZENOH_MODE)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", help="e.g. tcp/zenoh:7447 (repeatable)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", help="e.g. tcp/0.0.0.0:7447 (repeatable)")
    g.add_argument("--id", help="gateway id in its liveliness token (default DRIFTLOC_GATEWAY_ID, host-pid)")
    g.set_defaults(func=cmd_gateway)

    f = sub.add_parser(
        "forward",
        help="forward track summaries and drifter events to the webhooks and MQTT broker of "
        "DRIFTLOC_FORWARD_* (see GET /forwarding)",
    )
    f.add_argument("--once", action="store_true", help="one pass (queue new events, send what is due) and exit")
    f.set_defaults(func=cmd_forward)

    w = sub.add_parser("worker", help="claim and run background jobs (model rebuilds)")
    w.add_argument("--drain", action="store_true", help="exit once no job is ready")
    _dask_args(w)
    w.set_defaults(func=cmd_worker)

    r = sub.add_parser(
        "rebuild", help="rebuild models from ROMS forecasts: once (--roms) or for each new file (--watch)"
    )
    source = r.add_mutually_exclusive_group(required=True)
    source.add_argument("--roms", metavar="FILE_OR_DIR", help="a forecast file or a directory of them")
    source.add_argument(
        "--watch",
        metavar="SOURCE",
        help="queue a rebuild for each new forecast file in SOURCE: a directory, an S3 prefix in NOAA's "
        "OFS layout (s3://noaa-nos-ofs-pds/wcofs/netcdf) or a THREDDS catalog.xml URL",
    )
    r.add_argument(
        "--series",
        action="store_true",
        help="with --watch: each new file rebuilds one time-varying model of every watched file",
    )
    r.add_argument(
        "--lookback-days", type=int, default=2, help="S3 prefix: day folders listed back from today (2; -1: all)"
    )
    r.add_argument("--match", default="*.nc", help="S3/catalogue: file name glob to take (*.nc)")
    r.add_argument("--reader", choices=("roms", "croco", "cf"), help="forecast reader (default: from each file's content)")
    r.add_argument("--grid", metavar="FILE", help="separate grid file (CROCO *_grd.nc); never rebuilt from itself")
    r.add_argument("--time-origin", metavar="ISO", help="calendar origin of a time axis since initialization (CROCO)")
    r.add_argument("--depths", type=parse_depths, help="comma-separated depths in m (default DRIFTLOC_REBUILD_DEPTHS)")
    r.add_argument("--dt", type=float, help="model time step in s (default DRIFTLOC_REBUILD_DT_S)")
    r.add_argument("--validity", type=float, metavar="S", help="validity after the last record in s")
    r.add_argument("--every", type=parse_duration, default=parse_duration("1h"), help="watch interval (1h)")
    r.add_argument("--settle", type=parse_duration, default=10.0, help="skip files modified this recently (10s)")
    r.add_argument("--once", action="store_true", help="with --watch: look once and exit")
    r.add_argument("--queue-only", action="store_true", help="only queue the jobs; workers run them")
    _dask_args(r)
    r.set_defaults(func=cmd_rebuild)

    c = sub.add_parser(
        "calibrate",
        help="fit r and the compass accuracy q of a registered model to its stored logs with surfacing fixes; "
        "register the fit as a new model version",
        description="Queues (and, without --queue-only, runs here) a calibrate job: driftloc calibrate's fit over "
        "the logs the model localized that carry an end fix, a share held back to report the gain.",
    )
    c.add_argument("--model", required=True, metavar="MODEL_ID", help="the registered model to calibrate")
    c.add_argument("--roms", nargs="+", help="ROMS file(s) to rebuild its chain from (default: the model's source)")
    c.add_argument("--r", type=parse_numbers, help="r grid, e.g. 0.4,0.6,0.8,0.95 (the default)")
    c.add_argument("--q", type=parse_numbers, help="q grid, e.g. 0.5,0.6,0.7,0.8,0.9 (the default)")
    c.add_argument("--holdout", type=float, help="share of logs held back (default 0.25)")
    c.add_argument("--seed", type=int, help="seed of the held-back split (default 0)")
    c.add_argument("--queue-only", action="store_true", help="only queue the job; a worker runs it")
    c.set_defaults(func=cmd_calibrate)
