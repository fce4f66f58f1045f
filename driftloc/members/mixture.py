"""Localization exact over a persistent member: the mixture of the members' posteriors.

The member ``k`` is a hidden variable drawn once for the whole log (prior ``rho_k``). Given the
readings ``o`` (and the fixes), the posterior over members is ``w_k ∝ rho_k p(o | k)``, each
``p(o | k)`` the member's own forward likelihood, and the marginal of the cell at step t is the
mixture ``sum_k w_k p(x_t | o, k)`` (Bayesian model averaging over the members). The credible
regions are those of the mixture's marginals; the point track is the Viterbi path of the most
probable member.

Each member runs the existing decoders (:func:`driftloc.hmm.forward_backward`,
:func:`driftloc.hmm.viterbi`) on its own chain; the mixture is accumulated member by member with
a running log-sum-exp, so memory is one member's marginals plus the mixture's. A member under
which the log is impossible (or whose end fix is unreachable) gets weight 0; when every member
fails, the first member's error is raised.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from driftloc.cells import CellGrid
from driftloc.errors import ImpossibleLogError
from driftloc.hmm.credible import credible_region
from driftloc.hmm.decoding import forward_backward
from driftloc.hmm.headings import log_inputs
from driftloc.hmm.inputs import check_level, check_start
from driftloc.hmm.structures import CompassHMM
from driftloc.log import CompassLog


@dataclass(frozen=True, eq=False)
class MemberInput:
    """One member's decoder inputs over its own states.

    Attributes:
        hmm: the member's HMM (a log's view of it for heading or magnetic logs).
        obs: ``(T,)`` readings (rows of ``hmm``'s table).
        pi: ``(S,)`` start distribution over the member's states.
        end_log: ``(S,)`` end-fix log-weights, or ``None``.
        cell_of: ``(S,)`` int64 water cell of each state, -1 for the outside state's ghosts;
            ``None``: the states are the water cells.
    """

    hmm: CompassHMM
    obs: NDArray[np.integer]
    pi: NDArray[np.float64]
    end_log: NDArray[np.float64] | None = None
    cell_of: NDArray[np.int64] | None = None


def member_input(
    hmm: CompassHMM,
    log: CompassLog,
    pi: ArrayLike,
    end_log: ArrayLike | None = None,
    *,
    outside: bool = True,
    compass_sigma_deg: float | None = None,
) -> MemberInput:
    """The decoder inputs of ``log`` on one member, as :func:`driftloc.hmm.localize` prepares
    them: with ``outside`` and an open chain, over the chain plus its outside state (``pi`` and
    ``end_log`` are ``(N,)`` over the water cells and embedded); then the log's own emission
    view (:func:`driftloc.hmm.headings.log_inputs`)."""
    n = hmm.n
    p = check_start(pi, n)
    end = None if end_log is None else np.asarray(end_log, dtype=np.float64)
    cell_of = None
    if outside and hmm.chain.leaks:
        wo, hmm = hmm.with_outside()
        p = wo.embed(p, 0.0)
        end = None if end is None else wo.embed(end, -np.inf)
        cell_of = wo.cell_of
    inputs = log_inputs(hmm, log, compass_sigma_deg=compass_sigma_deg)
    return MemberInput(inputs.hmm, inputs.obs, p, end, cell_of)


@dataclass(frozen=True, eq=False)
class MemberPosterior:
    """The posterior of a log under K members (persistent or switching).

    Attributes:
        log_likelihood: ``log sum_k rho_k p(readings [, end fix] | k)`` (the switching model's
            own likelihood for :mod:`~driftloc.members.switching`).
        member_log_likelihood: ``(K,)`` float64 ``log p(readings [, end fix] | k)`` (``-inf``:
            impossible under the member); for the switching model the log of the posterior
            weight relative to the prior.
        weights: ``(K,)`` float64 posterior probability of each member (for the switching
            model, of the member at the last step).
        marginals: ``(T + 1, N)`` float64 mixture marginal of the water cells at every step.
        outside: ``(T + 1,)`` float64 mixture probability of being outside the domain.
        level: credible level of :meth:`credible_regions` by default.
    """

    log_likelihood: float
    member_log_likelihood: NDArray[np.float64]
    weights: NDArray[np.float64]
    marginals: NDArray[np.float64]
    outside: NDArray[np.float64]
    level: float = 0.9

    @property
    def best(self) -> int:
        """The most probable member."""
        return int(np.argmax(self.weights))

    @property
    def k(self) -> int:
        return int(self.weights.size)

    @cached_property
    def map_cells(self) -> NDArray[np.int64]:
        """``(T + 1,)`` int64 water cell of highest mixture marginal per step."""
        return np.argmax(self.marginals, axis=1).astype(np.int64)

    def credible_regions(self, level: float | None = None) -> tuple[NDArray[np.int64], ...]:
        """The smallest set of states holding ``level`` of the mixture at every step: water cell
        ids by decreasing probability, -1 standing for the outside state."""
        lv = check_level(self.level if level is None else level)
        out = []
        for row, o in zip(self.marginals, self.outside, strict=True):
            states = credible_region(np.append(row, o), lv)
            out.append(np.where(states == row.size, -1, states).astype(np.int64))
        return tuple(out)

    def mean_xy(self, grid: CellGrid) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(T + 1,)`` posterior mean position in metres on ``grid``'s plane, given inside."""
        m = self.marginals / np.maximum(self.marginals.sum(axis=1, keepdims=True), 1e-300)
        return m @ grid.x.astype(np.float64), m @ grid.y.astype(np.float64)


def fold(
    marginals: NDArray[np.floating], cell_of: NDArray[np.int64] | None, n: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(T + 1, S)`` marginals over a member's states as ``(T + 1, N)`` over the water cells and
    ``(T + 1,)`` outside mass."""
    m = np.asarray(marginals, dtype=np.float64)
    if cell_of is None:
        return m, np.zeros(m.shape[0])
    water = np.zeros((m.shape[0], n))
    inside = cell_of >= 0
    water[:, cell_of[inside]] = m[:, inside]
    return water, m[:, ~inside].sum(axis=1)


def mixture_posterior(
    inputs: Sequence[MemberInput],
    prior: ArrayLike,
    n: int,
    *,
    start_record: int = 0,
    level: float = 0.9,
) -> MemberPosterior:
    """The mixture over persistent members (module docs): one dense forward-backward per member
    (:func:`driftloc.hmm.forward_backward` with ``marginals=True``), accumulated with a running
    log-sum-exp. ``prior`` ``(K,)``, ``n`` the number of water cells.

    Raises:
        ImpossibleLogError: the log is impossible under every member (the first member's error).
    """
    rho = np.asarray(prior, dtype=np.float64)
    if rho.shape != (len(inputs),):
        raise ValueError(f"prior has shape {rho.shape}, for {len(inputs)} members")
    rho = rho / rho.sum()
    level = check_level(level)
    ll = np.full(len(inputs), -np.inf)
    acc: NDArray[np.float64] | None = None
    acc_out: NDArray[np.float64] | None = None
    top = -np.inf  # the accumulators hold sum_k rho_k exp(ll_k - top) * marginals_k
    first_error: ImpossibleLogError | None = None
    for k, mi in enumerate(inputs):
        if rho[k] <= 0:
            continue
        try:
            post = forward_backward(
                mi.hmm, mi.obs, mi.pi, end_log=mi.end_log, start_record=start_record, marginals=True, level=level
            )
        except ImpossibleLogError as exc:  # the end fix unreachable included
            first_error = first_error or exc
            continue
        assert post.marginals is not None
        ll[k] = post.log_likelihood
        water, out = fold(post.marginals, mi.cell_of, n)
        tot = water.sum(axis=1) + out  # float32 marginals: renormalise each step
        water /= tot[:, None]
        out = out / tot
        score = float(np.log(rho[k]) + ll[k])
        if acc is None or acc_out is None:
            acc, acc_out, top = water.copy(), out.copy(), score
            continue
        if score > top:
            shrink = np.exp(top - score)
            acc *= shrink
            acc_out *= shrink
            top = score
        w = np.exp(score - top)
        acc += w * water
        acc_out += w * out
    if acc is None or acc_out is None:
        assert first_error is not None
        raise first_error
    logw = np.log(np.where(rho > 0, rho, 1.0)) + ll
    logw[rho <= 0] = -np.inf
    total = float(np.logaddexp.reduce(logw))
    weights = np.exp(logw - total)
    norm = acc.sum(axis=1) + acc_out
    return MemberPosterior(
        log_likelihood=total,
        member_log_likelihood=ll,
        weights=weights,
        marginals=acc / norm[:, None],
        outside=acc_out / norm,
        level=level,
    )
