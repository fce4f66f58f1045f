"""Model registry: register built artifacts, list and choose models for a log, and load them
through the process's :class:`~service.storage.modelcache.ModelCache`."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from sqlalchemy import and_, bindparam, select
from sqlalchemy.orm import Session

from driftloc.errors import ModelError
from driftloc.model import ModelMeta, load_model, read_meta
from service.errors import (
    InvalidInput,
    InvalidModelArtifact,
    ModelConflict,
    ModelNotFound,
    ModelUnavailable,
    NoMatchingModel,
)
from service.storage.modelcache import LoadedModel, ModelCache, prepare
from service.storage.pagination import Keyset, parse_datetime, parse_str
from service.storage.tables import ModelRecord, ModelStatus
from service.storage.types import parse_utc, utcnow

log = logging.getLogger(__name__)

MODEL_ORDER = Keyset(columns=(ModelRecord.registered_at, ModelRecord.id),
                     parsers=(parse_datetime, parse_str))


def expand_user(path: str) -> Path:
    """``path`` with a leading ``~`` or ``~user`` expanded; :class:`InvalidInput` when there is
    no such user (``Path.expanduser`` raises ``RuntimeError`` then)."""
    try:
        return Path(path).expanduser()
    except RuntimeError as exc:
        raise InvalidInput(f"cannot expand {path.split('/', 1)[0]!r}: {exc}") from None


def _record_from_meta(meta: ModelMeta, doc: dict, checksum: str, path: Path) -> ModelRecord:
    lon_min, lat_min, lon_max, lat_max = meta.bbox
    return ModelRecord(
        id=meta.model_id, name=meta.name, depth=meta.depth, dt=meta.dt, r=meta.r,
        rule=meta.rule, boundary=meta.boundary, lon_min=lon_min, lat_min=lat_min,
        lon_max=lon_max, lat_max=lat_max, valid_from=parse_utc(meta.valid_from),
        valid_to=parse_utc(meta.valid_to), n_cells=meta.n_cells,
        time_varying=meta.time_varying, artifact_path=str(path), checksum=checksum,
        status=ModelStatus.active, created_at=parse_utc(meta.created) or utcnow(),
        registered_at=utcnow(), summary=dict(doc.get("summary", {})),
        reader=(meta.forecast or {}).get("reader"), forecast_variables=(meta.forecast or {}).get("velocity"),
    )


_EPOCH = datetime(1, 1, 1, tzinfo=UTC)


def _fmt(t: datetime | None) -> str:
    return "open" if t is None else t.isoformat().replace("+00:00", "Z")


#: an active model whose region contains the point (``b_lon``, ``b_lat``) in degrees
MODEL_COVERS = and_(
    ModelRecord.status == ModelStatus.active,
    ModelRecord.lon_min <= bindparam("b_lon"), ModelRecord.lon_max >= bindparam("b_lon"),
    ModelRecord.lat_min <= bindparam("b_lat"), ModelRecord.lat_max >= bindparam("b_lat"),
)
#: the models :data:`MODEL_COVERS` (built once: it runs for every upload)
_MODELS_AT = select(ModelRecord).where(MODEL_COVERS)


class ModelRegistry:
    """Registration, lookup and choice of models; loading goes through the :class:`ModelCache`."""

    def __init__(self, model_dir: Path, cache: ModelCache) -> None:
        self.model_dir = model_dir.resolve()
        self.cache = cache

    # -- registration -----------------------------------------------------------------------

    def resolve(self, path: str) -> Path:
        """An artifact path as given (absolute) or relative to the model directory, symlinks
        resolved; :class:`InvalidModelArtifact` unless it lies inside the model directory (the
        service reads artifacts from nowhere else, whatever a caller names)."""
        p = expand_user(path)
        where = (p if p.is_absolute() else self.model_dir / p).resolve()
        if not where.is_relative_to(self.model_dir):
            raise InvalidModelArtifact(
                f"{path!r} is not inside the model directory {self.model_dir} (DRIFTLOC_MODEL_DIR): "
                "models are registered only from there"
            )
        return where

    def register(self, session: Session, path: str) -> tuple[ModelRecord, bool]:
        """Verify the artifact at ``path`` (every checksum) and register it as active.

        Returns the record and whether it was newly created; registering the same artifact
        again returns the existing record. Raises :class:`InvalidModelArtifact` (not a model,
        corrupt, tampered) or :class:`ModelConflict` (same id, other content).
        """
        try:
            where = self.resolve(path)
            meta, doc, checksum = read_meta(where)
            model = load_model(where, expected_checksum=checksum)
        except (OSError, ValueError) as exc:  # ModelError is a ValueError; so are NUL bytes
            raise InvalidModelArtifact(str(exc)) from exc
        existing = session.get(ModelRecord, meta.model_id)
        if existing is not None:
            if existing.checksum != checksum:
                raise ModelConflict(
                    f"model {meta.model_id} is registered with checksum {existing.checksum[:12]}..."
                    f" but {where} has {checksum[:12]}...",
                )
            return existing, False
        record = _record_from_meta(meta, doc, checksum, where)
        session.add(record)
        session.commit()
        self.cache.put((record.id, checksum), prepare(model))
        return record, True

    # -- lookup -------------------------------------------------------------------------------

    def list_page(
        self, session: Session, *, limit: int, cursor: str | None
    ) -> tuple[list[ModelRecord], str | None]:
        """A page of registered models, oldest registration first, and the next cursor."""
        return MODEL_ORDER.page(session, select(ModelRecord), limit=limit, cursor=cursor)

    def get(self, session: Session, model_id: str) -> ModelRecord:
        record = session.get(ModelRecord, model_id)
        if record is None:
            raise ModelNotFound(f"no model with id {model_id!r}")
        return record

    def pick(
        self, session: Session, *, lon: float, lat: float, depth: float, when: datetime
    ) -> ModelRecord:
        """The active model whose region contains (lon, lat), whose depth equals ``depth`` and
        whose valid window contains ``when`` (the newest such window, then the newest
        registration). Raises :class:`NoMatchingModel` naming what is missing."""
        here = session.scalars(_MODELS_AT, {"b_lon": lon, "b_lat": lat}).all()
        return self.choose(here, lon=lon, lat=lat, depth=depth, when=when)

    def choose(
        self, here: Sequence[ModelRecord], *, lon: float, lat: float, depth: float, when: datetime
    ) -> ModelRecord:
        """:meth:`pick` among ``here``, the active models whose region contains (lon, lat)
        (:data:`MODEL_COVERS`, read by the caller: the upload path reads them in the
        statement that stores the log)."""
        if not here:
            raise NoMatchingModel(
                f"no registered model covers the start position (lat {lat}, lon {lon})",
                missing=["region"],
            )
        at_depth = [m for m in here if m.depth == depth]
        in_time = [m for m in here if self._valid(m, when)]
        both = [m for m in at_depth if self._valid(m, when)]
        if both:
            return max(both, key=lambda m: (m.valid_from or _EPOCH, m.registered_at))
        missing = [name for name, found in (("depth", at_depth), ("date", in_time)) if not found]
        depths = ", ".join(f"{d:g} m" for d in sorted({m.depth for m in here}))
        windows = "; ".join(sorted({f"{_fmt(m.valid_from)} .. {_fmt(m.valid_to)}" for m in here}))
        raise NoMatchingModel(
            f"no model at the start position (lat {lat}, lon {lon}) is for depth {depth:g} m "
            f"and valid at {_fmt(when)}; models there: depths {depths}, valid {windows}",
            missing=missing or ["depth", "date"],
        )

    @staticmethod
    def _valid(m: ModelRecord, when: datetime) -> bool:
        return (m.valid_from is None or m.valid_from <= when) and (
            m.valid_to is None or when <= m.valid_to
        )

    # -- loading ------------------------------------------------------------------------------

    def load(self, record: ModelRecord) -> LoadedModel:
        """The loaded model of ``record``, from the cache or read (and verified) once."""

        def _read() -> LoadedModel:
            try:
                return prepare(load_model(record.artifact_path, expected_checksum=record.checksum))
            except (ModelError, OSError) as exc:
                raise ModelUnavailable(f"model {record.id} cannot be loaded: {exc}") from exc

        return self.cache.get((record.id, record.checksum), _read)

    def is_loaded(self, record: ModelRecord) -> bool:
        return (record.id, record.checksum) in self.cache

    def active(self, session: Session) -> list[ModelRecord]:
        """Active models, newest registration first."""
        return list(session.scalars(
            select(ModelRecord).where(ModelRecord.status == ModelStatus.active)
            .order_by(ModelRecord.registered_at.desc(), ModelRecord.id)
        ))

    def warm(self, session: Session) -> int:
        """Load the newest active models (up to the cache size); returns how many loaded. Ends
        the session's transaction before loading."""
        records = self.active(session)[: self.cache.maxsize]
        for record in records:
            session.expunge(record)
        session.rollback()  # no transaction held while models are read and checksummed (seconds)
        loaded = 0
        for record in records:
            try:
                self.load(record)
                loaded += 1
            except ModelUnavailable as exc:
                log.warning("%s", exc)
        return loaded
