"""Model artifacts: a built chain plus its analysis, saved to and loaded from one directory.

Layout of a model directory (format version :data:`FORMAT_VERSION`)::

    model.json     metadata (ModelMeta), the analysis summary, the metastable regions' figures
                   and the sha256 of every other file
    cells.nc       per-cell geometry, velocities and analysis (NetCDF written by xarray, read
                   with netCDF4 alone: loading a model does not import xarray), grid shape
    absorption.npz absorption probabilities, sparse (N, g) CSR
    metastable.npz per-cell metastable region, membership and exit probabilities (version 2)
    P_000.npz ...  one scipy.sparse CSR transition matrix per step (per record in models
                   written before forecast time, ``time_axis = "records"``)
    member_01_P_000.npz ..., members.npz
                   forecast-error members beyond the model's own chain, when built with
                   members (:mod:`driftloc.members.store`; ``members`` in model.json)

Version 2 added the metastable regions; version 1 models still load (``Model.metastable`` is then
``None``; ``driftloc analyze`` computes them on the fly).

``save_model`` writes into a temporary sibling directory and renames it into place, so a reader
never sees a half-written artifact; an existing model at the target is replaced only once the new
one is complete. ``load_model`` verifies the format version and every file's checksum and raises
:class:`~driftloc.errors.ModelError` on any mismatch (corrupt, tampered or incompatible).
The model's ``checksum`` is the sha256 of ``model.json``, which pins every other file.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import uuid
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from driftloc.analysis import Groups, Metastable, Region, TransientGroup, analyze, metastable_regions
from driftloc.analysis.metastable import MIN_CELLS
from driftloc.cellmap import Chain
from driftloc.cells import CellGrid
from driftloc.errors import ModelError
from driftloc.geo import LocalProjection
from driftloc.members import Members
from driftloc.members.store import load_members, save_members
from driftloc.timeline import iso as _iso

if TYPE_CHECKING:  # xarray writes cells.nc; reading it needs netCDF4 only
    import xarray as xr

FORMAT_VERSION = 2
#: versions this driftloc reads (1: before the metastable regions)
SUPPORTED_VERSIONS = (1, 2)
META_FILE = "model.json"
CELLS_FILE = "cells.nc"
ABSORPTION_FILE = "absorption.npz"
METASTABLE_FILE = "metastable.npz"


@dataclass(frozen=True)
class ModelMeta:
    """What a model is: where, which depth, when, and how it was built.

    ``bbox`` is ``(lon_min, lat_min, lon_max, lat_max)`` in degrees of the water cells, padded by
    half a cell; ``valid_from``/``valid_to`` ISO-8601 UTC strings (``None`` = unbounded): the
    time the chain covers (:attr:`driftloc.cellmap.Chain.covers`); ``record_times`` the start of
    each matrix's step; ``dt`` in seconds, ``depth`` in metres (positive down).
    """

    name: str
    depth: float
    dt: float
    r: float
    rule: str
    boundary: str
    samples: int
    littoral: int
    bbox: tuple[float, float, float, float]
    valid_from: str | None
    valid_to: str | None
    record_times: tuple[str | None, ...]
    source: str
    source_sha256: str | None
    n_cells: int
    grid_shape: tuple[int, int]
    time_varying: bool
    created: str
    format_version: int = FORMAT_VERSION
    #: perfect-motion integrator; models written before it was recorded used the Euler step
    integrator: str = "euler"
    model_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    #: a frozen (one-record) model: the ISO time of the record it holds, or the start of its
    #: time-mean window; ``None`` for a time-varying model (inferred for models written before)
    frozen_time: str | None = None
    #: what the source records are: "snapshot" (``cell_methods: ocean_time: point``), "average"
    #: (``ocean_time: mean`` or a ROMS averages file), "mixed" (a series of both) or "unknown"
    time_sampling: str = "unknown"
    #: ISO (start, end) of the ``--time-mean`` window a frozen model averages; ``None``: one record
    time_mean_window: tuple[str, str] | None = None
    #: ``"steps"``: matrix k maps ``[record_times[k], record_times[k] + dt)`` through the records
    #: interpolated in time (:mod:`driftloc.timeline`); ``"records"``: one matrix per record, each
    #: a frozen record (models written before forecast time; served by time all the same)
    time_axis: str = "records"
    #: ``"open"``: images beyond the grid's edge left the domain (rows sum to 1 - exit);
    #: ``"closed"``: they were snapped to the nearest water cell. The default is not the build
    #: default (open): it reads artifacts written before open edges, which have no such entry
    edges: str = "closed"
    #: how many source records the chain's steps integrate through (``None``: not recorded)
    source_records: int | None = None
    #: the compass accuracy ``q`` (:class:`~driftloc.hmm.Emission`) fitted to the fleet's logs by
    #: ``driftloc calibrate``; ``None``: not calibrated (users pass ``--q``, default 0.8)
    compass_q: float | None = None
    #: what ``driftloc calibrate`` fitted and measured (grid, logs, likelihood and error gain on
    #: the held-back logs, the model it came from); ``None``: not calibrated
    calibration: dict[str, Any] | None = None
    #: how the forecast was read (:mod:`driftloc.readers`): ``reader``, ``reader_reason``,
    #: ``velocity`` (the variables), ``grid``, ``member`` ...; ``None``: not recorded
    forecast: dict[str, str] | None = None

    def covers(self, lon: float, lat: float) -> bool:
        """Whether (lon, lat) in degrees lies in the model's bounding box."""
        lo0, la0, lo1, la1 = self.bbox
        return lo0 <= lon <= lo1 and la0 <= lat <= la1

    def valid_at(self, t: datetime) -> bool:
        """Whether time ``t`` (aware or UTC-naive) lies in the model's valid window."""
        ts = t.astimezone(UTC).replace(tzinfo=None) if t.tzinfo else t
        if self.valid_from and ts < datetime.fromisoformat(self.valid_from.rstrip("Z")):
            return False
        if self.valid_to and ts > datetime.fromisoformat(self.valid_to.rstrip("Z")):
            return False
        return True


@dataclass(frozen=True, eq=False)
class Model:
    """A loaded model: the chain, its analysis (classes and metastable regions) and metadata;
    ``path`` and ``checksum`` once saved. ``metastable`` is ``None`` for version-1 artifacts;
    ``members`` the forecast-error members (member 0 is ``chain``), ``None`` without."""

    chain: Chain
    groups: Groups
    meta: ModelMeta
    path: Path | None = None
    checksum: str | None = None
    metastable: Metastable | None = None
    members: Members | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-ready description: metadata, the attractor / transient-group summary and, when
        present, the metastable regions (``metastable``) and how they were found
        (``metastable_info``)."""
        out = {"meta": asdict(self.meta), "checksum": self.checksum, **self.groups.summary()}
        if self.metastable is not None:
            out["metastable"] = self.metastable.summary()
            out["metastable_info"] = self.metastable.info()
        if self.members is not None:
            out["members"] = self.members.summary()
        return out


def make_model(
    chain: Chain,
    *,
    name: str = "model",
    source: str = "",
    source_sha256: str | None = None,
    littoral: int = 1,
    validity_s: float | None = None,
    groups: Groups | None = None,
    metastable: Metastable | None = None,
    time_sampling: str = "unknown",
    time_mean_window: tuple[str, str] | None = None,
    source_records: int | None = None,
    compass_q: float | None = None,
    calibration: dict[str, Any] | None = None,
    forecast: dict[str, str] | None = None,
    members: Members | None = None,
) -> Model:
    """Analyse ``chain`` (classes unless ``groups`` is given, metastable regions unless
    ``metastable`` is given or the chain has fewer than 3 cells) and attach metadata.

    ``time_sampling`` and ``time_mean_window`` describe the records behind a frozen chain
    (see :class:`ModelMeta`); ``frozen_time`` is the chain's record time when it has one matrix.
    ``compass_q`` and ``calibration`` record a ``driftloc calibrate`` fit; ``forecast`` how the
    forecast was read (reader and variables); ``members`` the forecast-error members
    (:mod:`driftloc.members`), member 0 being ``chain``.

    The valid window is the time the chain covers (:attr:`Chain.covers`): its steps for a
    time-varying chain, the record time plus the build's ``validity_s`` for a frozen one (the
    frozen-field assumption: a forecast's currents stand for the next ``validity_s`` seconds).
    ``validity_s`` given here replaces a frozen chain's; it is unbounded when the records carry
    no time.
    """
    if validity_s is not None and not chain.time_varying and not np.isnat(chain.times[0]):
        chain = replace(chain, valid_until=chain.times[0] + np.timedelta64(int(round(validity_s)), "s"))
    groups = groups if groups is not None else analyze(chain.P[0], exit=chain.exit_probability(0))
    if metastable is None and chain.n >= MIN_CELLS:
        metastable = metastable_regions(chain, attractor=groups.attractor)
    g = chain.grid
    half_lon = float(np.nanmedian(g.dx)) / (111_320.0 * max(np.cos(np.deg2rad(np.mean(g.lat))), 1e-6)) / 2
    half_lat = float(np.nanmedian(g.dy)) / 111_320.0 / 2
    bbox = (
        float(g.lon.min() - half_lon),
        float(g.lat.min() - half_lat),
        float(g.lon.max() + half_lon),
        float(g.lat.max() + half_lat),
    )
    times = chain.times
    covers = chain.covers
    meta = ModelMeta(
        name=name,
        depth=chain.depth,
        dt=chain.dt,
        r=chain.r,
        rule=chain.rule,
        boundary=chain.boundary,
        samples=chain.samples,
        littoral=littoral,
        bbox=bbox,
        valid_from=_iso(covers[0]) if covers else None,
        valid_to=_iso(covers[1]) if covers else None,
        record_times=tuple(_iso(t) for t in times),
        source=source,
        source_sha256=source_sha256,
        n_cells=chain.n,
        grid_shape=(int(g.shape[0]), int(g.shape[1])),
        time_varying=chain.time_varying,
        integrator=chain.integrator,
        frozen_time=None if chain.time_varying else _iso(times[0]),
        time_sampling=time_sampling,
        time_mean_window=time_mean_window,
        time_axis="steps",
        edges=chain.edges,
        source_records=source_records,
        compass_q=None if compass_q is None else float(compass_q),
        calibration=calibration,
        forecast=None if forecast is None else {str(k): str(v) for k, v in forecast.items()},
        created=datetime.now(UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z"),
    )
    if members is not None and members.chains[0] is not chain:
        members = replace(members, chains=(chain, *members.chains[1:]))
    return Model(chain=chain, groups=groups, meta=meta, metastable=metastable, members=members)


def sha256_file(path: str | os.PathLike[str]) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _cells_dataset(model: Model) -> xr.Dataset:
    import xarray as xr

    ch, g, gr = model.chain, model.chain.grid, model.groups
    ds = xr.Dataset(
        {
            "index": ("cell", g.index),
            "lon": ("cell", g.lon, {"units": "degrees_east"}),
            "lat": ("cell", g.lat, {"units": "degrees_north"}),
            "x": ("cell", g.x, {"units": "m"}),
            "y": ("cell", g.y, {"units": "m"}),
            "dx": ("cell", g.dx, {"units": "m"}),
            "dy": ("cell", g.dy, {"units": "m"}),
            "u": (("record", "cell"), ch.u, {"units": "m s-1"}),
            "v": (("record", "cell"), ch.v, {"units": "m s-1"}),
            "record_time": ("record", ch.times.astype("datetime64[ns]")),
            **({"exit": (("record", "cell"), np.stack(ch.exit), {"units": "1"})} if ch.exit else {}),
            "attractor": ("cell", gr.attractor),
            "group": ("cell", gr.group),
            "domiciles": (("cell", "word"), gr.domiciles),
            "attractor_sizes": ("attractor_index", gr.attractor_sizes),
            **(
                {
                    "grid_x": (("eta", "xi"), g.grid_x, {"units": "m"}),
                    "grid_y": (("eta", "xi"), g.grid_y, {"units": "m"}),
                }
                if g.grid_x is not None and g.grid_y is not None
                else {}
            ),
        },
        attrs={
            "ny": g.shape[0],
            "nx": g.shape[1],
            "proj_lon0": g.projection.lon0,
            "proj_lat0": g.projection.lat0,
            "n_scc": gr.n_scc,
        },
    )
    if gr.time_to_absorption is not None:
        ds["time_to_absorption"] = ("cell", gr.time_to_absorption, {"units": "steps"})
    if gr.exit_probability is not None:
        ds["exit_probability"] = ("cell", gr.exit_probability, {"units": "1"})
    if gr.exit_time is not None:
        ds["exit_time"] = ("cell", gr.exit_time, {"units": "steps"})
    return ds


#: CF time units as xarray writes them: ``<unit> since <reference>``
_TIME_UNITS = re.compile(r"^\s*(\w+)\s+since\s+(.+?)\s*$")
_UNIT_NS = {
    "days": 86_400 * 10**9, "hours": 3_600 * 10**9, "minutes": 60 * 10**9, "seconds": 10**9,
    "milliseconds": 10**6, "microseconds": 10**3, "nanoseconds": 1,
}
_NAT = np.iinfo(np.int64).min


def _decode_times(values: np.ndarray, units: str) -> np.ndarray:
    """``datetime64[ns]`` of CF ``values`` in ``units`` (``"hours since 2024-10-17 01:00:00"``);
    the int64 minimum (xarray's NaT) decodes to NaT."""
    m = _TIME_UNITS.match(units)
    if m is None or m.group(1) not in _UNIT_NS:
        raise ValueError(f"record_time units {units!r} are not '<days|hours|...> since <time>'")
    ref = np.datetime64(m.group(2).replace(" ", "T", 1), "ns")
    raw = np.asarray(values)
    nat = raw == _NAT if raw.dtype.kind in "iu" else ~np.isfinite(raw)
    step = _UNIT_NS[m.group(1)]
    if raw.dtype.kind in "iu":
        offsets = np.where(nat, 0, raw).astype(np.int64) * step
    else:
        offsets = np.round(np.where(nat, 0.0, raw) * step).astype(np.int64)
    out = ref + offsets.astype("timedelta64[ns]")
    out[nat] = np.datetime64("NaT", "ns")
    return out


def _read_cells(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The variables of a model's ``cells.nc`` by name as numpy arrays (fill values as written:
    NaN for floats, as xarray writes them; ``record_time`` decoded to ``datetime64[ns]``) and
    its global attributes."""
    import netCDF4

    cells: dict[str, np.ndarray] = {}
    with netCDF4.Dataset(path) as nc:
        nc.set_auto_mask(False)
        attrs = {name: nc.getncattr(name) for name in nc.ncattrs()}
        for name, var in nc.variables.items():
            data = np.asarray(var[...])
            cells[name] = _decode_times(data, var.getncattr("units")) if name == "record_time" else data
    return cells, attrs


def save_model(model: Model, out_dir: str | os.PathLike[str]) -> Model:
    """Write ``model`` to directory ``out_dir`` atomically (in the current format version, also
    when it was loaded from an older one); returns it with ``path``/``checksum``."""
    model = replace(model, meta=replace(model.meta, format_version=FORMAT_VERSION))
    out = Path(out_dir).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        tmp.chmod(0o755)
        files: dict[str, str] = {}
        _cells_dataset(model).to_netcdf(tmp / CELLS_FILE, engine="netcdf4")
        files[CELLS_FILE] = sha256_file(tmp / CELLS_FILE)
        if model.groups.absorption is not None:
            sp.save_npz(tmp / ABSORPTION_FILE, sp.csr_matrix(model.groups.absorption), compressed=True)
            files[ABSORPTION_FILE] = sha256_file(tmp / ABSORPTION_FILE)
        if model.metastable is not None:
            _save_metastable(model.metastable, tmp / METASTABLE_FILE)
            files[METASTABLE_FILE] = sha256_file(tmp / METASTABLE_FILE)
        for k, P in enumerate(model.chain.P):
            name = f"P_{k:03d}.npz"
            sp.save_npz(tmp / name, sp.csr_matrix(P), compressed=True)
            files[name] = sha256_file(tmp / name)
        members_doc = None
        if model.members is not None:
            if model.members.chains[0] is not model.chain:
                raise ValueError("the model's members must have the model's chain as member 0")
            names, members_doc = save_members(model.members, tmp)
            files.update({name: sha256_file(tmp / name) for name in names})
        doc = {
            "format_version": FORMAT_VERSION,
            "meta": asdict(model.meta),
            "transient_groups": [
                {"domiciles": list(t.domiciles), "cells": t.cells, **({"leaves": True} if t.leaves else {})}
                for t in model.groups.transient_groups
            ],
            "summary": model.groups.summary(),
            "files": files,
        }
        if model.metastable is not None:
            doc["metastable"] = _metastable_doc(model.metastable)
        if members_doc is not None:
            doc["members"] = members_doc
        (tmp / META_FILE).write_text(json.dumps(doc, indent=2, sort_keys=True))
        checksum = sha256_file(tmp / META_FILE)
        if out.exists():
            old = out.with_name(f".{out.name}.old-{uuid.uuid4().hex[:8]}")
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return Model(
        chain=model.chain,
        groups=model.groups,
        meta=model.meta,
        path=out,
        checksum=checksum,
        metastable=model.metastable,
        members=model.members,
    )


def read_meta(path: str | os.PathLike[str]) -> tuple[ModelMeta, dict[str, Any], str]:
    """Metadata, the raw ``model.json`` document and its checksum, without loading matrices."""
    p = Path(path)
    mf = p / META_FILE
    if not mf.is_file():
        raise ModelError(f"{p}: not a driftloc model directory (no {META_FILE})")
    try:
        raw = mf.read_bytes()
        doc = json.loads(raw)
    except (OSError, ValueError) as exc:
        raise ModelError(f"{mf}: unreadable model metadata ({exc})") from exc
    version = doc.get("format_version") if isinstance(doc, dict) else None
    if version not in SUPPORTED_VERSIONS:
        raise ModelError(
            f"{p}: model format version {version!r} is not supported"
            f" (this driftloc reads versions {', '.join(map(str, SUPPORTED_VERSIONS))})"
        )
    try:
        m = dict(doc["meta"])
        m["bbox"] = tuple(m["bbox"])
        m["grid_shape"] = tuple(m["grid_shape"])
        m["record_times"] = tuple(m["record_times"])
        if m.get("time_mean_window") is not None:
            m["time_mean_window"] = tuple(m["time_mean_window"])
        if "frozen_time" not in m and len(m["record_times"]) == 1:
            m["frozen_time"] = m["record_times"][0]  # written before it was recorded: one record
        meta = ModelMeta(**m)
    except (KeyError, TypeError) as exc:
        raise ModelError(f"{mf}: malformed model metadata ({exc})") from exc
    return meta, doc, hashlib.sha256(raw).hexdigest()


def _plain_file_name(name: object) -> bool:
    """A file name of the model directory itself: no path separator, not absolute, not ``.`` or
    ``..`` (so ``model.json`` cannot make the loader read or checksum files elsewhere)."""
    return (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and "/" not in name
        and "\\" not in name
        and "\0" not in name
        and not os.path.isabs(name)
    )


def load_model(path: str | os.PathLike[str], expected_checksum: str | None = None) -> Model:
    """Load and verify a model directory.

    Raises:
        ModelError: missing files, checksum mismatch (corrupt or tampered), wrong format
            version, or ``expected_checksum`` (e.g. from a registry) differing from the artifact.
    """
    p = Path(path)
    meta, doc, checksum = read_meta(p)
    if expected_checksum is not None and checksum != expected_checksum:
        raise ModelError(
            f"{p}: checksum {checksum[:12]}... differs from the registered {expected_checksum[:12]}...: the artifact was changed"
        )
    files = doc.get("files", {})
    if not isinstance(files, dict):
        raise ModelError(f"{p}: malformed model metadata (files is not an object)")
    for name, digest in files.items():
        if not _plain_file_name(name):
            raise ModelError(f"{p}: {META_FILE} names the file {name!r}: only plain names inside the model directory")
        f = p / name
        if not f.is_file():
            raise ModelError(f"{p}: missing file {name}")
        if sha256_file(f) != digest:
            raise ModelError(f"{p}: checksum mismatch for {name}: the file is corrupt or was modified")
    try:
        ds, attrs = _read_cells(p / CELLS_FILE)
        mats = tuple(sp.load_npz(p / f"P_{k:03d}.npz").tocsr() for k in range(len(meta.record_times)))
        absorption = sp.load_npz(p / ABSORPTION_FILE).tocsr() if ABSORPTION_FILE in files else None
        metastable = (
            _load_metastable(p / METASTABLE_FILE, doc["metastable"])
            if METASTABLE_FILE in files and "metastable" in doc
            else None
        )
    except Exception as exc:  # checksums matched, so this is an incompatible writer
        raise ModelError(f"{p}: cannot read model data ({type(exc).__name__}: {exc})") from exc
    proj = LocalProjection(float(attrs["proj_lon0"]), float(attrs["proj_lat0"]))
    grid = CellGrid(
        shape=(int(attrs["ny"]), int(attrs["nx"])),
        index=ds["index"].astype(np.int64),
        lon=ds["lon"],
        lat=ds["lat"],
        x=ds["x"],
        y=ds["y"],
        dx=ds["dx"],
        dy=ds["dy"],
        projection=proj,
        grid_x=ds["grid_x"] if "grid_x" in ds else None,
        grid_y=ds["grid_y"] if "grid_y" in ds else None,
    )
    chain = Chain(
        grid=grid,
        P=mats,
        u=ds["u"],
        v=ds["v"],
        times=ds["record_time"].astype("datetime64[s]"),
        dt=meta.dt,
        r=meta.r,
        rule=meta.rule,
        boundary=meta.boundary,
        samples=meta.samples,
        depth=meta.depth,
        integrator=meta.integrator,
        edges=meta.edges,
        exit=tuple(np.asarray(e, dtype=np.float64) for e in ds["exit"]) if "exit" in ds else (),
        valid_until=(np.datetime64(meta.valid_to.rstrip("Z"), "s") if meta.valid_to else np.datetime64("NaT", "s")),
    )
    groups = Groups(
        attractor=ds["attractor"].astype(np.int32),
        group=ds["group"].astype(np.int32),
        attractor_sizes=ds["attractor_sizes"].astype(np.int64),
        transient_groups=tuple(
            TransientGroup(
                domiciles=tuple(int(d) for d in t["domiciles"]),
                cells=int(t["cells"]),
                leaves=bool(t.get("leaves", False)),
            )
            for t in doc.get("transient_groups", [])
        ),
        domiciles=ds["domiciles"].astype(np.uint64),
        absorption=absorption,
        time_to_absorption=ds["time_to_absorption"] if "time_to_absorption" in ds else None,
        n_scc=int(attrs["n_scc"]),
        exit_probability=ds["exit_probability"] if "exit_probability" in ds else None,
        exit_time=ds["exit_time"] if "exit_time" in ds else None,
    )
    try:
        members = load_members(p, doc["members"], chain) if isinstance(doc.get("members"), dict) else None
    except Exception as exc:  # checksums matched, so this is an incompatible writer
        raise ModelError(f"{p}: cannot read the model's members ({type(exc).__name__}: {exc})") from exc
    return Model(
        chain=chain,
        groups=groups,
        meta=meta,
        path=p.resolve(),
        checksum=checksum,
        metastable=metastable,
        members=members,
    )


#: Metastable fields stored in model.json (the per-cell arrays go to metastable.npz)
_MS_SCALARS = ("method", "k_rule", "solver", "exit_rule", "dt", "horizon_steps", "min_membership")


def _metastable_doc(ms: Metastable) -> dict[str, Any]:
    return {"regions": ms.summary(), **{f: getattr(ms, f) for f in _MS_SCALARS}}


def _save_metastable(ms: Metastable, path: Path) -> None:
    arrays = {
        "label": ms.label.astype(np.int16),
        "membership": ms.membership.astype(np.float32),
        "exit_within": ms.exit_within.astype(np.float32),
        "exit_mask": ms.exit_mask.astype(bool),
        "values": ms.values.astype(np.float64),
        "residuals": ms.residuals.astype(np.float64),
    }
    if ms.label_end is not None:
        arrays["label_end"] = ms.label_end.astype(np.int16)
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


def _load_metastable(path: Path, doc: dict[str, Any]) -> Metastable:
    with np.load(path) as z:
        arrays = {name: z[name] for name in z.files}
    return Metastable(
        label=arrays["label"].astype(np.int16),
        membership=arrays["membership"].astype(np.float32),
        exit_within=arrays["exit_within"].astype(np.float32),
        values=arrays["values"],
        residuals=arrays["residuals"],
        label_end=arrays["label_end"].astype(np.int16) if "label_end" in arrays else None,
        regions=tuple(Region.from_dict(r) for r in doc["regions"]),
        method=str(doc["method"]),
        k_rule=str(doc["k_rule"]),
        solver=str(doc["solver"]),
        exit_rule=str(doc["exit_rule"]),
        exit_mask=arrays["exit_mask"].astype(bool),
        dt=float(doc["dt"]),
        horizon_steps=int(doc["horizon_steps"]),
        min_membership=float(doc["min_membership"]),
    )
