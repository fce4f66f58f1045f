"""Localize a drifter with forecast-error members (:func:`localize_members`): the steps of
:func:`driftloc.hmm.localize` with the posterior over members.

The track is that of :func:`driftloc.hmm.localize` on the most probable member (its Viterbi
path, warnings, end fix and validity), with the mixture's posterior in place of the member's:
the credible regions, the marginal of the path's cell, the final marginal behind the flow and
metastable regions, the probability of being outside and the log-likelihood are the
mixture's; :attr:`~driftloc.hmm.track.Track.members` holds the posterior over the members.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from driftloc.analysis import Groups, Metastable
from driftloc.errors import UnreachableEndError
from driftloc.hmm import surfacing
from driftloc.hmm.credible import cell_areas_km2
from driftloc.hmm.emission import Emission
from driftloc.hmm.fixes import check_depth, record_for_time
from driftloc.hmm.localization import DEFAULT_OPTIONS, decode, fix_weights, summarise
from driftloc.hmm.options import LocalizeOptions
from driftloc.hmm.structures import CompassHMM
from driftloc.hmm.track import Credible, MemberWeights, Track
from driftloc.log import CompassLog
from driftloc.members.ensemble import Members
from driftloc.members.mixture import MemberPosterior, member_input, mixture_posterior
from driftloc.members.switching import switching_posterior


@dataclass(frozen=True, eq=False)
class MemberModel:
    """The members' HMMs, built once per model and reused for every log.

    Attributes:
        hmms: one :class:`~driftloc.hmm.CompassHMM` per member (the same emission).
        prior: ``(K,)`` float64 prior probability of each member.
        labels: a name per member.
        switch: probability per step that the member is drawn afresh (``None`` or 0:
            persistent, the mixture).
    """

    hmms: tuple[CompassHMM, ...]
    prior: NDArray[np.float64]
    labels: tuple[str, ...]
    switch: float | None = None

    @classmethod
    def of(
        cls,
        members: Members,
        emission: Emission | None = None,
        switch: float | None = None,
        first: CompassHMM | None = None,
    ) -> MemberModel:
        """The HMMs of ``members`` with ``emission`` (``first``: member 0's, already built)."""
        hmms = [first if first is not None else CompassHMM(members.chains[0], emission)]
        hmms += [CompassHMM(c, hmms[0].emission) for c in members.chains[1:]]
        return cls(tuple(hmms), members.prior, members.labels, switch)

    @property
    def k(self) -> int:
        return len(self.hmms)


def member_posterior(
    model: MemberModel,
    log: CompassLog,
    start: ArrayLike,
    end_log: ArrayLike | None,
    options: LocalizeOptions,
    record: int,
) -> MemberPosterior:
    """The posterior over members and cells of ``log`` from the ``(N,)`` start distribution and
    end-fix log-weights (the mixture, or the switching member with ``model.switch``)."""
    inputs = [
        member_input(h, log, start, end_log, outside=True, compass_sigma_deg=options.compass_sigma_deg)
        for h in model.hmms
    ]
    n = model.hmms[0].n
    if not model.switch:  # None or 0: the persistent member, the same model as the block chain at s = 0
        return mixture_posterior(inputs, model.prior, n, start_record=record, level=options.level)
    return switching_posterior(inputs, model.prior, n, model.switch, start_record=record, level=options.level)


def localize_members(
    model: MemberModel,
    log: CompassLog,
    options: LocalizeOptions = DEFAULT_OPTIONS,
    *,
    groups: Groups | None = None,
    metastable: Metastable | None = None,
    start_prob: ArrayLike | None = None,
    start_record: int | None = None,
) -> Track:
    """Localize ``log`` exactly over the members (module docs); arguments as
    :func:`driftloc.hmm.localize`.

    Raises:
        LogError, FixError, ImpossibleLogError: as :func:`driftloc.hmm.localize` (the log
            impossible under every member).
    """
    best_hmm = model.hmms[0]
    chain = best_hmm.chain
    check_depth(chain, log)
    grid = chain.grid
    fixes = fix_weights(grid, log, options, start_prob=start_prob)
    record = record_for_time(chain, log.start_time) if start_record is None else int(start_record)
    try:
        post = member_posterior(model, log, fixes.start, fixes.end_log, options, record)
    except UnreachableEndError:
        if options.end != "fix" or log.end is None:
            raise
        # no member reaches the fix: the reachable cells nearest to it, as decode() does
        nearest = surfacing.nearest_reachable_weights(grid, log.end, options.max_offset_km)
        post = member_posterior(model, log, fixes.start, nearest, options, record)
    decoded = decode(model.hmms[post.best], log, fixes, options, start_record=start_record)
    surfacing.check_strict(decoded.warnings, options.strict)
    decoded = replace(decoded, final=post.marginals[-1].copy(), outside_probability=float(post.outside[-1]))
    track = summarise(log, decoded, options, groups=groups, metastable=metastable)
    return replace(
        track,
        posterior=_path_marginal(post, track.cells),
        log_likelihood=post.log_likelihood,
        credible=_credible(post, grid, options),
        members=MemberWeights(weights=post.weights, labels=model.labels, best=post.best, switch=model.switch),
    )


def _path_marginal(post: MemberPosterior, cells: NDArray[np.int64]) -> NDArray[np.float64]:
    """``(T + 1,)`` mixture marginal of the path's cell at each point (outside: the outside
    probability)."""
    t = np.arange(cells.size)
    inside = post.marginals[t, np.maximum(cells, 0)]
    return np.where(cells < 0, post.outside, inside).astype(np.float64)


def _credible(post: MemberPosterior, grid: object, options: LocalizeOptions) -> Credible:
    """The mixture's credible regions: their size, area and (when asked) cells."""
    regions = post.credible_regions(options.level)
    area = cell_areas_km2(grid)  # type: ignore[arg-type]
    sizes = np.array([r.size for r in regions], dtype=np.int64)
    km2 = np.array([float(area[r[r >= 0]].sum()) for r in regions], dtype=np.float64)
    return Credible(level=options.level, area_km2=km2, n_cells=sizes, cells=regions if options.region_cells else None)
