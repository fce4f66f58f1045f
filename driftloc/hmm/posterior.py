"""The forward-backward passes behind :func:`~driftloc.hmm.forward_backward` and
:func:`~driftloc.hmm.localize`: the scaled algorithm (each forward vector normalised to sum 1,
the scale factors give the log-likelihood) in single-thread numba sweeps
(:mod:`driftloc.hmm.kernels.forward_backward`). The forward pass visits only the successors of
the cells holding mass (pushing from them while they are few, pulling by destination once they
fill the window); the backward pass turns each forward vector into its marginal and its
summaries on the way (:mod:`driftloc.hmm.kernels.credible`: marginal of a given path's cell, MAP
cell, smallest credible region and its area). Per-record ``(9, E)`` tables of
``P_ij Q[sym_ij, o]`` (<= 32 MiB) spare the products. The dense ``(T + 1, N)`` float32 marginals
are returned only on request.

Two memory layouts of the same sweeps (``method=``, the same numbers bit for bit):

``"fused"`` (``(T + 1) N <= FUSED_MAX_ENTRIES``: the service's models): :func:`fused`
    All T + 1 forward vectors kept, in per-thread buffers reused across calls
    (:mod:`driftloc.hmm.workspace`). :func:`~driftloc.hmm.localize` then finds the Viterbi path
    with the max-product recursion restricted to the cells its posterior allows
    (:mod:`driftloc.hmm.restricted`): the path of :func:`~driftloc.hmm.viterbi`, bit for bit.
``"checkpointed"`` (larger problems): :func:`checkpointed`
    To keep memory at ``O(sqrt(T) N)`` instead of ``O(T N)``, a forward vector is kept every
    ``K = ceil(sqrt(T + 1))`` steps and each block's vectors are recomputed from it on the way
    back (the forward sweep runs twice); :func:`~driftloc.hmm.localize` runs
    :func:`~driftloc.hmm.viterbi` (``T N`` bytes of back-pointers, parallel for large chains)
    first.

One set of kernels serves both layouts (bench/localize.py ``--large`` measures them on a large
grid).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, Literal, get_args

import numpy as np
from numpy.typing import NDArray

from driftloc.hmm.credible import Summaries
from driftloc.hmm.inputs import impossible, unreachable_end
from driftloc.hmm.kernels.forward_backward import backward_summaries, path_marginals, push_forward
from driftloc.hmm.restricted import RestrictedViterbi
from driftloc.hmm.results import Posterior, ViterbiResult
from driftloc.hmm.structures import CompassHMM, FusedPlan
from driftloc.hmm.workspace import workspace

#: how the forward-backward passes keep their vectors (``method=`` of
#: :func:`~driftloc.hmm.forward_backward` and :class:`~driftloc.hmm.LocalizeOptions`)
PosteriorMethod = Literal["auto", "fused", "checkpointed"]
POSTERIOR_METHODS: tuple[str, ...] = get_args(PosteriorMethod)

#: the fused passes keep all T + 1 forward vectors and (for the Viterbi) score rows, 8 bytes
#: each per cell and step, and a list of the cells the Viterbi reached (4 bytes each at most):
#: "auto" uses them up to this many ``(T + 1) * N`` entries (40 MB)
FUSED_MAX_ENTRIES = 2_000_000


def use_fused(method: PosteriorMethod | str, n: int, T: int) -> bool:
    """Whether ``method`` runs :func:`fused` (else :func:`checkpointed`) for ``n`` cells and T
    readings: ``"auto"`` does up to :data:`FUSED_MAX_ENTRIES` entries ``(T + 1) n``."""
    if method == "auto":
        return (T + 1) * n <= FUSED_MAX_ENTRIES
    if method in POSTERIOR_METHODS:
        return method == "fused"
    raise ValueError(f"unknown method {method!r}; choose auto, fused or checkpointed")


def fused(
    hmm: CompassHMM,
    obs: NDArray[np.int8],
    pi: NDArray[np.float64],
    end: NDArray[np.float64] | None,
    used: list[int],
    step_block: NDArray[np.int64],
    *,
    do_viterbi: bool,
    path: NDArray[np.int64] | None,
    level: float,
    marginals: bool,
) -> tuple[ViterbiResult | None, Posterior]:
    """Forward-backward with its summaries in two single-thread sweeps over all T + 1 stored
    forward vectors (:func:`~driftloc.hmm.kernels.forward_backward.push_forward`,
    :func:`~driftloc.hmm.kernels.forward_backward.backward_summaries`), then, with
    ``do_viterbi``, the Viterbi path restricted to the cells its posterior allows
    (:class:`~driftloc.hmm.restricted.RestrictedViterbi`: exact); the summaries then report the
    marginal of that path (else of ``path``). ``O(T N)`` memory in per-thread buffers reused
    across calls, no per-step Python.

    ``obs`` ``(T,)``, ``pi`` ``(N,)`` checked and normalised, ``end`` ``(N,)`` end-fix
    log-weights or None, ``used``/``step_block`` the records of the log
    (:func:`~driftloc.hmm.structures.log_records`)."""
    n, T = hmm.n, int(obs.size)
    plan = hmm.fused_plan(used)
    ws = workspace(T, n)
    win = ws.win
    # the dense marginals must be zero outside the windows: a fresh buffer
    alphas = np.zeros((T + 1, n), dtype=np.float64) if marginals else ws.alphas
    alphas[0] = pi
    scales = np.empty(T, dtype=np.float64)
    fdead, low = _forward(hmm, plan, obs, step_block, alphas, win, scales, ws.act)
    best_path = RestrictedViterbi(hmm, obs, pi, end, step_block, plan, alphas, ws) if do_viterbi else None
    if fdead >= 0:
        if best_path is not None:  # the Viterbi's error comes first (as viterbi() before forward_backward())
            best_path.run(0.0)
        raise impossible(obs, int(fdead))
    lo, hi = win[T]
    alpha_T = np.zeros(n, dtype=np.float64)  # the row holds stale values outside its window
    alpha_T[lo:hi] = alphas[T, lo:hi]
    beta_T, log_c_end = end_beta(alpha_T, end, T)  # the Viterbi's end-fix error, same words
    p_end = None if end is None else end_p_value(alpha_T, end)
    log_lik = float(np.sum(np.log(scales)) + log_c_end)
    ws.beta[T % 2] = beta_T
    summ = Summaries(T + 1, hmm.chain.grid, level)
    ok = _backward(hmm, plan, obs, step_block, scales, alphas, win, ws.beta, summ.outputs())
    final = alpha_T
    final[lo:hi] = alphas[T, lo:hi]
    vres = None
    if best_path is not None:  # alphas now holds the marginals
        vres = best_path.best(log_lik, win, ok, float(low))
        path = vres.path
    if path is not None:
        summ.path_prob = path_marginals(alphas, win, path)
    dense = alphas.astype(np.float32) if marginals else None
    return vres, replace(summ.posterior(log_lik, final, dense), end_p_value=p_end)


def checkpointed(
    hmm: CompassHMM,
    obs: NDArray[np.int8],
    pi: NDArray[np.float64],
    end: NDArray[np.float64] | None,
    used: list[int],
    step_block: NDArray[np.int64],
    path: NDArray[np.int64] | None,
    level: float,
    marginals: bool,
) -> Posterior:
    """Forward-backward in ``O(sqrt(T) N)`` memory with the kernels of :func:`fused`: the forward
    pass keeps a checkpoint every ``K = ceil(sqrt(T + 1))`` steps, the backward pass recomputes
    each block's forward vectors from its checkpoint and turns them into marginals and
    summaries; the same numbers as :func:`fused`, bit for bit (arguments as there)."""
    n, T = hmm.n, int(obs.size)
    plan = hmm.fused_plan(used)
    K = max(1, math.isqrt(T + 1) + (0 if math.isqrt(T + 1) ** 2 == T + 1 else 1))
    starts = range(0, T, K)  # block k: steps s..e = min(s + K, T), its rows s..e
    store = np.zeros((len(starts), n), dtype=np.float64)  # alpha_s of each block, zero outside its window
    store[0] = pi
    rows = np.zeros((K + 1, n), dtype=np.float64)
    win = np.empty((T + 1, 2), dtype=np.int64)
    scales = np.empty(T, dtype=np.float64)
    act = np.empty(n, dtype=np.int64)

    def forward(k: int) -> int:  # alpha_s..alpha_e of block k into rows[: e - s + 1]
        s, e = starts[k], min(starts[k] + K, T)
        rows[0] = store[k]
        first = win[s].copy()
        dead, _ = _forward(hmm, plan, obs[s:e], step_block[s:e], rows[: e - s + 1], win[s : e + 1], scales[s:e], act)
        if s > 0:  # the kernel marks its first row's window [0, N): the true one (the block before's
            # last) keeps the backward sweep and the summaries of that row inside it
            win[s] = first
        return dead

    for k, s in enumerate(starts):
        dead = forward(k)
        if dead >= 0:
            raise impossible(obs, s + dead)
        if k + 1 < len(starts):
            store[k + 1] = rows[min(s + K, T) - s]
    m = T - starts[-1]
    beta_T, log_c_end = end_beta(rows[m].copy(), end, T)
    p_end = None if end is None else end_p_value(rows[m], end)
    log_lik = float(np.sum(np.log(scales)) + log_c_end)

    summ = Summaries(T + 1, hmm.chain.grid, level)
    dense = np.zeros((T + 1, n), dtype=np.float32) if marginals else None
    beta = np.empty((2, n), dtype=np.float64)
    beta[m % 2] = beta_T
    final = np.empty(0)
    for k in range(len(starts) - 1, -1, -1):
        s = starts[k]
        e = min(s + K, T)
        m = e - s
        if k < len(starts) - 1:  # the last block's vectors are still in rows
            forward(k)
            beta[m % 2] = beta[0]  # beta_e, left in row 0 by the block after (a no-op for even m)
        sl = slice(s, e + 1)
        _backward(hmm, plan, obs[s:e], step_block[s:e], scales[s:e], rows[: m + 1], win[sl], beta, summ.outputs(sl))
        # row m (step e) is summarised again here, with the same bits as by the block after
        if final.size == 0:
            final = rows[m].copy()
        if path is not None:
            if summ.path_prob is None:
                summ.path_prob = np.zeros(T + 1, dtype=np.float64)
            summ.path_prob[sl] = path_marginals(rows[: m + 1], win[sl], path[sl])
        if dense is not None:
            dense[sl] = rows[: m + 1]
    return replace(summ.posterior(log_lik, final, dense), end_p_value=p_end)


def _forward(
    hmm: CompassHMM,
    plan: FusedPlan,
    obs: NDArray[np.int8],
    step_block: NDArray[np.int64],
    rows: NDArray[np.float64],
    win: NDArray[np.int64],
    scales: NDArray[np.float64],
    act: NDArray[np.int64],
) -> tuple[int, float]:
    """:func:`~driftloc.hmm.kernels.forward_backward.push_forward` of ``len(obs)`` steps from
    ``rows[0]`` over the plan's structures."""
    return push_forward(
        obs, step_block, plan.ptr, plan.code, plan.p, hmm.Qt, plan.w, plan.ptr_d, plan.code_d, plan.w_d, rows, win, scales,
        act, plan.halo,
    )  # fmt: skip


def _backward(
    hmm: CompassHMM,
    plan: FusedPlan,
    obs: NDArray[np.int8],
    step_block: NDArray[np.int64],
    scales: NDArray[np.float64],
    rows: NDArray[np.float64],
    win: NDArray[np.int64],
    beta: NDArray[np.float64],
    outputs: tuple[Any, ...],
) -> bool:
    """:func:`~driftloc.hmm.kernels.forward_backward.backward_summaries` of ``len(obs)`` steps
    over the plan's structures, into the summary arrays ``outputs``."""
    return bool(
        backward_summaries(
            obs, step_block, plan.ptr, plan.code, plan.p, hmm.Qt, plan.w, scales, rows, win, beta, *outputs
        )
    )


def end_beta(
    alpha_T: NDArray[np.float64], end: NDArray[np.float64] | None, T: int
) -> tuple[NDArray[np.float64], float]:
    """Scaled beta at the last step T ``(N,)`` and ``log c_end = log sum_j alpha_T[j] e(j)`` from
    the normalised ``alpha_T`` ``(N,)`` and the end-fix log-weights ``e`` (None: no end fix), in
    log space so that a sharp soft end fix cannot underflow."""
    if end is None:
        return np.where(alpha_T > 0, 1.0, 0.0), 0.0
    alive = alpha_T > 0
    with np.errstate(divide="ignore"):
        s = np.where(alive, np.log(np.where(alive, alpha_T, 1.0)) + end, -np.inf)
    mx = float(s.max())
    if not np.isfinite(mx):
        raise unreachable_end(T)
    log_c = mx + float(np.log(np.exp(s - mx).sum()))
    with np.errstate(over="ignore"):
        beta = np.where(alive, np.exp(np.minimum(end - log_c, 700.0)), 0.0)
    return beta, log_c


def end_p_value(alpha_T: NDArray[np.float64], end: NDArray[np.float64]) -> float:
    """How surprising an end fix is: under the model given the readings the last cell is
    distributed as the filtered ``alpha_T`` ``(N,)``; the fix's value is the largest ``alpha_T``
    among the cells it allows (log-weight within 2 of its best: the accuracy disc of a hard fix),
    and the p-value the probability of a last cell no more likely than that. 1 when the fix is
    at the most likely place, 0 when it is unreachable; docs/model.md gives the threshold."""
    best = float(end.max())
    allowed = end >= best - 2.0
    seen = float(alpha_T[allowed].max(initial=0.0)) if np.isfinite(best) else 0.0
    if seen <= 0.0:
        return 0.0
    return float(min(1.0, alpha_T[alpha_T <= seen].sum()))
