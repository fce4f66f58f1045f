"""The tunable options of :func:`~driftloc.hmm.localize` (:class:`LocalizeOptions`), checked once
when they are made."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Literal

from driftloc.hmm.fixes import StartMode
from driftloc.hmm.posterior import POSTERIOR_METHODS, PosteriorMethod
from driftloc.timeline import VALIDITY_POLICIES, ValidityPolicy

EndMode = Literal["fix", "soft", "hard", "ignore"]
START_MODES: tuple[str, ...] = ("deterministic", "neighbourhood", "neighborhood", "uniform")
END_MODES: tuple[str, ...] = ("fix", "soft", "hard", "ignore")


@dataclass(frozen=True)
class LocalizeOptions:
    """How to localize a log: the fixes, the summaries, the validity policy and the decoders.

    Attributes:
        start: ``"deterministic"`` (all mass on the start fix's cell), ``"neighbourhood"``
            (uniform within ``start_radius_km`` of the fix, or ``start_ring`` grid steps of its
            cell; one ring by default) or ``"uniform"`` (:func:`driftloc.hmm.start_distribution`).
        start_radius_km, start_ring: the neighbourhood of a ``"neighbourhood"`` start (km, grid
            steps; at most one of them).
        end: with an end fix in the log, ``"fix"`` (the track ends at the fix, the path reaching
            a cell within its ``accuracy_m``: :mod:`driftloc.hmm.surfacing`), ``"soft"``
            (Gaussian weights, ``end_sigma_km``), ``"hard"`` (only cells within
            ``end_radius_km``) or ``"ignore"``.
        end_sigma_km, end_radius_km: the soft and hard end weights' scales in km (default one
            cell size).
        max_offset_km: farthest a fix may lie from water in km (default 3 cell sizes).
        level: probability of the credible regions, in (0, 1].
        region_cells: also return the credible regions' cells (:attr:`Credible.cells`) when
            the dense ``(T + 1) N`` marginals fit in :data:`~driftloc.hmm.localization.
            REGION_MAX_ENTRIES` (off by default: it keeps the dense marginals and sorts every
            step's, several times the cost of the summaries).
        compass_sigma_deg: heading noise in degrees for a heading log (default: the log's own,
            else :data:`driftloc.hmm.headings.DEFAULT_COMPASS_SIGMA_DEG`).
        validity: model steps of the log outside the time the model covers: ``"hold"`` uses the
            nearest matrix and warns, ``"refuse"`` raises (:func:`driftloc.timeline.check_validity`).
        strict: raise :class:`~driftloc.errors.FixError` instead of returning a track with
            warnings.
        method: ``"fused"`` (forward-backward keeping all forward vectors, then the Viterbi path
            restricted by the posterior, on the calling thread), ``"checkpointed"`` (Viterbi
            then forward-backward in bounded memory) or ``"auto"``
            (:func:`~driftloc.hmm.forward_backward`); the same track either way.
        threads: parallel parts of the checkpointed method's Viterbi (``None``: automatic).

    Raises:
        ValueError: naming the field, when a value is out of its range.
    """

    start: StartMode = "deterministic"
    start_radius_km: float | None = None
    start_ring: int | None = None
    end: EndMode = "fix"
    end_sigma_km: float | None = None
    end_radius_km: float | None = None
    max_offset_km: float | None = None
    level: float = 0.9
    region_cells: bool = False
    compass_sigma_deg: float | None = None
    validity: ValidityPolicy = "hold"
    strict: bool = False
    method: PosteriorMethod = "auto"
    threads: int | None = None

    def __post_init__(self) -> None:
        _choice("start", self.start, START_MODES)
        _choice("end", self.end, END_MODES, what="end mode")
        _choice("validity", self.validity, VALIDITY_POLICIES, what="validity policy")
        _choice("method", self.method, POSTERIOR_METHODS, what="method")
        if self.start_radius_km is not None and self.start_ring is not None:
            raise ValueError("LocalizeOptions: give start_radius_km or start_ring, not both")
        _number("start_radius_km", self.start_radius_km, minimum=0.0)
        _number("end_radius_km", self.end_radius_km, minimum=0.0)
        _number("end_sigma_km", self.end_sigma_km, positive=True)
        _number("max_offset_km", self.max_offset_km, positive=True)
        _number("compass_sigma_deg", self.compass_sigma_deg, positive=True)
        if not (isinstance(self.level, numbers.Real) and 0.0 < self.level <= 1.0):
            raise ValueError(f"LocalizeOptions.level: credible level must be in (0, 1], got {self.level!r}")
        for name in ("start_ring", "threads"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, numbers.Integral) or isinstance(value, bool)):
                raise ValueError(f"LocalizeOptions.{name} must be an integer or None, got {value!r}")
        if self.start_ring is not None and self.start_ring < 0:
            raise ValueError(f"LocalizeOptions.start_ring must be >= 0, got {self.start_ring}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"LocalizeOptions.threads must be >= 1, got {self.threads}")


def _choice(name: str, value: object, allowed: tuple[str, ...], what: str = "mode") -> None:
    if value not in allowed:
        raise ValueError(f"LocalizeOptions.{name}: unknown {what} {value!r}; choose {', '.join(allowed)}")


def _number(name: str, value: float | None, *, minimum: float | None = None, positive: bool = False) -> None:
    """ValueError naming ``name`` unless ``value`` is None or a finite number in range."""
    if value is None:
        return
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    if ok and positive:
        ok = value > 0
    if ok and minimum is not None:
        ok = value >= minimum
    if not ok:
        bound = "> 0" if positive else f">= {minimum:g}"
        raise ValueError(f"LocalizeOptions.{name} must be a finite number {bound} or None, got {value!r}")
