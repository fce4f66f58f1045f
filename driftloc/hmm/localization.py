"""Localize a drifter from its compass log (:func:`localize`) in three steps, each usable on its
own: the fixes as weights over the model's cells (:func:`fix_weights`), the decoding of the log
on one chain (:func:`decode`: Viterbi path, posterior summaries, likelihood) and the summaries of
the decoded path as a :class:`~driftloc.hmm.track.Track` (:func:`summarise`).

With open edges (a chain with exits) the decoders run on the chain plus one absorbing state
"outside" whose readings are uniform (:mod:`driftloc.outside`): a track whose most likely path
leaves the domain ends there (:attr:`Track.outside`). An end fix, which lies in the domain,
rules out ending outside.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from driftloc.analysis import Groups, Metastable, RegionAt, region_at
from driftloc.cellmap import Chain
from driftloc.cells import CellGrid
from driftloc.declination import Declination
from driftloc.errors import UnreachableEndError
from driftloc.hmm import surfacing
from driftloc.hmm.credible import credible_region
from driftloc.hmm.decoding import forward_backward, viterbi
from driftloc.hmm.fixes import check_depth, end_log_weights, record_for_time, start_distribution
from driftloc.hmm.headings import log_inputs
from driftloc.hmm.inputs import check_end, check_start
from driftloc.hmm.options import LocalizeOptions
from driftloc.hmm.posterior import PosteriorMethod, fused, use_fused
from driftloc.hmm.results import Posterior, ViterbiResult
from driftloc.hmm.structures import CompassHMM, as_hmm, log_records
from driftloc.hmm.track import Credible, EndFix, Outside, Regions, Track
from driftloc.log import CompassLog
from driftloc.outside import WithOutside
from driftloc.timeline import Validity, check_validity

#: the credible regions' cells are returned when the dense marginals have at most this many
#: entries ``(T + 1) N`` (float64 while computed: 40 MB)
REGION_MAX_ENTRIES = 5_000_000
DEFAULT_OPTIONS = LocalizeOptions()


def localize(
    model: CompassHMM | Chain,
    log: CompassLog,
    options: LocalizeOptions = DEFAULT_OPTIONS,
    *,
    groups: Groups | None = None,
    metastable: Metastable | None = None,
    start_prob: ArrayLike | None = None,
    start_record: int | None = None,
) -> Track:
    """Localize a drifter from its compass log: the Viterbi track and its posterior summaries.

    Args:
        model: a prepared :class:`CompassHMM` (reused across logs) or a chain (with the default
            :class:`~driftloc.hmm.Emission`).
        log: the compass log (sectors or headings, :mod:`driftloc.hmm.headings`);
            ``log.interval_s`` must be a whole multiple of ``chain.dt``.
        options: how to localize (:class:`LocalizeOptions`).
        groups: the chain's long-term analysis, for region labels and attractor
            probabilities (:attr:`Track.regions`).
        metastable: the chain's metastable regions, for the last point's region and
            probabilities (:attr:`Track.metastable`).
        start_prob: an ``(N,)`` start distribution to use instead of ``options.start``'s.
        start_record: the chain's record of the first interval; default the record nearest to
            ``log.start_time`` (time-varying chains) or 0.

    Raises:
        LogError: interval or depth mismatch, fix on land or outside the grid, a log outside
            the model's time under ``validity="refuse"``.
        FixError: ``options.strict`` and the track would carry warnings.
        ImpossibleLogError: the log has zero probability under the model.
        ValueError: ``groups`` or ``metastable`` of another chain, a bad ``start_prob``.
    """
    hmm = as_hmm(model, None)
    check_depth(hmm.chain, log)
    fixes = fix_weights(hmm.chain.grid, log, options, start_prob=start_prob)
    decoded = decode(hmm, log, fixes, options, start_record=start_record)
    surfacing.check_strict(decoded.warnings, options.strict)
    return summarise(log, decoded, options, groups=groups, metastable=metastable)


@dataclass(frozen=True, eq=False)
class Fixes:
    """A log's fixes as weights over the N water cells of a grid.

    Attributes:
        start: ``(N,)`` float64 start distribution, summing to 1.
        end_log: ``(N,)`` float64 log-weights of the last cell (0 or negative, ``-inf`` for
            cells ruled out), ``None`` without an end fix or with the end mode ``"ignore"``.
        warnings: what the fixes warn about (a start fix moved to water).
    """

    start: NDArray[np.float64]
    end_log: NDArray[np.float64] | None
    warnings: tuple[str, ...] = ()


def fix_weights(
    grid: CellGrid, log: CompassLog, options: LocalizeOptions, *, start_prob: ArrayLike | None = None
) -> Fixes:
    """The start distribution and end-fix weights of ``log`` on ``grid`` under ``options``
    (``start_prob``: an ``(N,)`` start distribution instead of the start fix's).

    Raises:
        LogError: a fix on land or outside the grid (farther than ``options.max_offset_km``).
    """
    warnings: list[str] = []
    if start_prob is None:
        start = start_distribution(
            grid,
            log.start.lon,
            log.start.lat,
            options.start,
            radius_km=options.start_radius_km,
            ring=options.start_ring,
            max_offset_km=options.max_offset_km,
        )
        moved = surfacing.start_warning(grid, log.start)
        if moved is not None:
            warnings.append(moved)
    else:
        start = check_start(start_prob, grid.n)
    end_log = None
    if log.end is not None and options.end == "fix":
        end_log = surfacing.end_fix_weights(grid, log.end, options.max_offset_km)
    elif log.end is not None and options.end != "ignore":
        end_log = end_log_weights(
            grid,
            log.end.lon,
            log.end.lat,
            options.end,
            sigma_km=options.end_sigma_km,
            radius_km=options.end_radius_km,
            max_offset_km=options.max_offset_km,
        )
    return Fixes(start=start, end_log=end_log, warnings=tuple(warnings))


@dataclass(frozen=True, eq=False)
class Decoded:
    """One log decoded on one chain: the Viterbi path and the posterior along it.

    The decoders run over S states: the N water cells, plus the ghost cells of the outside
    state for an open chain (``with_outside``).

    Attributes:
        times: ``(T + 1,)`` datetime64[s] UTC of the model steps.
        states: ``(T + 1,)`` int64 Viterbi path over the S states.
        cells: ``(T + 1,)`` int64 its water cells, -1 outside.
        lon, lat: ``(T + 1,)`` float64 degrees of the path's state centres.
        log_probability: joint log-probability of the path (with the end-fix term).
        posterior: the forward-backward summaries over the S states (``final`` ``(S,)``;
            ``marginals`` ``(T + 1, S)`` only when the options ask for region cells and they fit).
        final: ``(N,)`` float64 posterior marginal of the last point over the water cells.
        outside_probability: posterior probability of being outside at the last point.
        end_fix: how the path met the end fix (``None``: none was used).
        declination: the magnetic declination applied to the readings, ``None`` in true north.
        validity: where the log lies against the time the chain covers.
        warnings: the fixes' warnings, then the validity's and the end fix's.
        with_outside: the chain plus its outside state, ``None`` for a closed chain.
    """

    times: NDArray[np.datetime64]
    states: NDArray[np.int64]
    cells: NDArray[np.int64]
    lon: NDArray[np.float64]
    lat: NDArray[np.float64]
    log_probability: float
    posterior: Posterior
    final: NDArray[np.float64]
    outside_probability: float
    end_fix: EndFix | None
    declination: Declination | None
    validity: Validity
    warnings: tuple[str, ...]
    with_outside: WithOutside | None

    @property
    def log_likelihood(self) -> float:
        """Log-likelihood of the readings (and the end fix) summed over all paths."""
        return self.posterior.log_likelihood


def decode(
    hmm: CompassHMM, log: CompassLog, fixes: Fixes, options: LocalizeOptions, *, start_record: int | None = None
) -> Decoded:
    """The Viterbi path of ``log`` on ``hmm`` and the posterior summaries along it, from the
    weights ``fixes`` (of ``hmm``'s grid), with an open chain's outside state.

    An end fix (mode ``"fix"``) that no path reaches is replaced by Gaussian weights around it
    (the reachable cells nearest the fix win) and the result warns. ``start_record``: as in
    :func:`localize`.

    Raises:
        LogError: interval mismatch, a log outside the chain's time under ``validity="refuse"``.
        ImpossibleLogError: the log has zero probability under the model.
    """
    chain = hmm.chain
    grid = chain.grid
    outside: WithOutside | None = None
    if chain.leaks:  # the decoders run on the chain plus its outside state
        outside, hmm = hmm.with_outside()
    inputs = log_inputs(hmm, log, compass_sigma_deg=options.compass_sigma_deg)
    held = check_validity(
        chain.covers, log.start_time, int(inputs.obs.size), chain.dt, options.validity, what=f"log {log.log_id!r}"
    )
    warnings = list(fixes.warnings)
    if held.warning is not None:
        warnings.append(held.warning)
    record = record_for_time(chain, log.start_time) if start_record is None else int(start_record)
    start, end_log = fixes.start, fixes.end_log
    if outside is not None:
        start = outside.embed(check_start(start, grid.n), 0.0)
        end_log = None if end_log is None else outside.embed(end_log, -np.inf)
    dense = options.region_cells and (inputs.obs.size + 1) * hmm.n <= REGION_MAX_ENTRIES
    level, method, threads = options.level, options.method, options.threads
    reachable = True
    try:
        best, post = _decode(inputs.hmm, inputs.obs, start, end_log, record, level, threads, method, dense)
    except UnreachableEndError:
        if options.end != "fix" or log.end is None:
            raise
        reachable = False
        nearest = surfacing.nearest_reachable_weights(grid, log.end, options.max_offset_km)
        nearest = nearest if outside is None else outside.embed(nearest, -np.inf)
        best, post = _decode(inputs.hmm, inputs.obs, start, nearest, record, level, threads, method, dense)
        last = int(best.path[-1] if outside is None else outside.cells(best.path[-1:])[0])
        warnings.append(surfacing.unreachable_warning(grid, log.end, float(grid.lon[last]), float(grid.lat[last])))
    else:
        if options.end == "fix" and post.end_p_value is not None and post.end_p_value < surfacing.END_P_THRESHOLD:
            warnings.append(surfacing.unlikely_warning(post.end_p_value))
    states = hmm.chain.grid  # the water cells, and the ghost cells beyond the edge
    return Decoded(
        times=inputs.times.astype("datetime64[s]"),
        states=best.path,
        cells=best.path if outside is None else outside.cells(best.path),
        lon=states.lon[best.path].astype(np.float64),
        lat=states.lat[best.path].astype(np.float64),
        log_probability=best.log_probability,
        posterior=post,
        final=post.final if outside is None else post.final[outside.state_of],
        outside_probability=0.0 if outside is None else outside.outside_mass(post.final),
        end_fix=None if end_log is None else EndFix(p_value=post.end_p_value, reachable=reachable),
        declination=inputs.declination,
        validity=held,
        warnings=tuple(warnings),
        with_outside=outside,
    )


def summarise(
    log: CompassLog,
    decoded: Decoded,
    options: LocalizeOptions,
    *,
    groups: Groups | None = None,
    metastable: Metastable | None = None,
) -> Track:
    """The :class:`Track` of a decoded log: the path (ending at the end fix with the end mode
    ``"fix"``), its credible regions, and with the chain's analysis its flow regions
    (``groups``) and metastable region (``metastable``).

    Raises:
        ValueError: ``groups`` or ``metastable`` cover another number of cells than the chain.
    """
    post = decoded.posterior
    assert post.path_prob is not None
    cells, final = decoded.cells, decoded.final
    mask = cells < 0
    lon, lat = decoded.lon.copy(), decoded.lat.copy()
    if log.end is not None and options.end == "fix":  # the surfacing fix is where the track ends
        lon[-1], lat[-1] = log.end.lon, log.end.lat
    region_cells = None
    if post.marginals is not None:
        rows = post.marginals.astype(np.float64)
        region_cells = tuple(_region_cells(credible_region(row, options.level), decoded.with_outside) for row in rows)
    left_at = decoded.times[int(np.argmax(mask))] if mask.any() else None
    outside = Outside(mask=mask, left_at=left_at, probability=decoded.outside_probability)
    return Track(
        log_id=log.log_id,
        times=decoded.times,
        cells=cells,
        lon=lon,
        lat=lat,
        posterior=post.path_prob,
        log_probability=decoded.log_probability,
        log_likelihood=post.log_likelihood,
        credible=Credible(
            level=options.level, area_km2=post.credible_area_km2, n_cells=post.credible_cells, cells=region_cells
        ),
        warnings=decoded.warnings,
        regions=None if groups is None else flow_regions(groups, cells, final),
        metastable=None if metastable is None else _metastable_at(metastable, cells, final),
        outside=outside,
        end_fix=decoded.end_fix,
        declination=decoded.declination,
        validity=decoded.validity,
    )


def flow_regions(groups: Groups, cells: NDArray[np.int64], final: NDArray[np.float64]) -> Regions:
    """The flow regions of a path of water ``cells`` (-1: outside) and its final ``(N,)``
    posterior marginal ``final`` under the analysis ``groups``."""
    if groups.attractor.size != final.size:
        raise ValueError(f"groups cover {groups.attractor.size} cells, the chain {final.size}")
    tables = _tables_of(groups)
    inside = tables.labels[np.maximum(cells, 0)].tolist()
    labels = tuple("outside" if c < 0 else r for c, r in zip(cells.tolist(), inside, strict=True))
    return Regions(
        final=labels[-1],
        attractors=tuple(f"B_{i + 1}" for i in range(groups.n_attractors)),
        absorption=None if tables.absorption_t is None else tables.absorption_t @ final,  # = final @ absorption
        labels=labels,
    )


def _metastable_at(metastable: Metastable, cells: NDArray[np.int64], final: NDArray[np.float64]) -> RegionAt | None:
    """The metastable region of the path's last cell under the final marginal, ``None`` for a
    drifter that left the domain (it is in no region)."""
    if metastable.label.size != final.size:
        raise ValueError(f"metastable regions cover {metastable.label.size} cells, the chain {final.size}")
    if cells[-1] < 0 or final.sum() <= 0:
        return None
    return region_at(metastable, cell=int(cells[-1]), posterior=final)


class _GroupTables(NamedTuple):
    labels: NDArray[np.object_]  #: ``(N,)`` region label of every cell (``Groups.label_of``)
    absorption_t: Any  #: ``(g, N)`` CSR transpose of ``Groups.absorption``, or None


_group_tables: weakref.WeakKeyDictionary[Groups, _GroupTables] = weakref.WeakKeyDictionary()


def _tables_of(groups: Groups) -> _GroupTables:
    """Per-cell labels and the transposed absorption matrix of an analysis, kept per analysis."""
    tables = _group_tables.get(groups)
    if tables is None:
        g = groups.n_attractors
        names = np.array([f"B_{a + 1}" for a in range(g)] + [tg.label for tg in groups.transient_groups], dtype=object)
        which = np.where(groups.attractor >= 0, groups.attractor, g + groups.group).astype(np.int64)
        absorption_t = None if groups.absorption is None else sp.csr_matrix(groups.absorption.T)
        tables = _group_tables[groups] = _GroupTables(names[which], absorption_t)
    return tables


def _region_cells(states: NDArray[np.int64], wo: WithOutside | None) -> NDArray[np.int64]:
    """A credible region's cell ids: the states themselves, or with an outside state the water
    cells among them and one -1 for the outside when any ghost is in it."""
    if wo is None:
        return states
    cells = wo.cells(states)
    inside = cells[cells >= 0]
    return np.append(inside, -1) if inside.size < cells.size else inside


def _decode(
    hmm: CompassHMM,
    obs: NDArray[np.integer],
    start: NDArray[np.float64],
    end_log: NDArray[np.float64] | None,
    record: int,
    level: float,
    threads: int | None,
    method: PosteriorMethod | str,
    dense: bool = False,
) -> tuple[ViterbiResult, Posterior]:
    """The Viterbi path and the posterior summaries along it, by the fused passes or
    :func:`viterbi` then :func:`forward_backward` (``method``: :class:`LocalizeOptions`); ``dense``:
    with the dense marginals."""
    n = hmm.n
    used, step_block = log_records(hmm, obs.size, record)
    if use_fused(method, n, int(obs.size)):
        fused_path, post = fused(
            hmm,
            obs,
            check_start(start, n),  # normalised once more, as viterbi() does: the same bits
            check_end(end_log, n),
            used,
            step_block,
            do_viterbi=True,
            path=None,
            level=level,
            marginals=dense,
        )
        assert fused_path is not None
        return fused_path, post
    best = viterbi(hmm, obs, start, end_log=end_log, start_record=record, threads=threads)
    post = forward_backward(
        hmm, obs, start, end_log=end_log, start_record=record, path=best.path, level=level, threads=threads,
        method="checkpointed", marginals=dense,
    )  # fmt: skip
    return best, post
