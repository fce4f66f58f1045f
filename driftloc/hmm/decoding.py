"""Public decoding: the most likely path (:func:`viterbi`), its joint log-probability or that of
any path (:func:`path_log_probability`), and the posterior marginals with their summaries
(:func:`forward_backward`).

The Viterbi recursion runs by destination over the packed predecessors of every cell
(:class:`~driftloc.hmm.structures.Predecessors`): O(T * nnz) time in a numba kernel
(:mod:`driftloc.hmm.kernels.viterbi`), never a dense ``N x N`` array. Back-pointers are the
predecessor slot, ``(T, N)`` uint8 when every in-degree is <= 255 (uint16 / uint32 otherwise),
so memory is ``T * N`` bytes plus the chain. Forward-backward is in :mod:`driftloc.hmm.posterior`.

All kernels release the GIL: threads of one process decode concurrently, each on its own
buffers. The parallel kernels use numba's threading layer (OpenMP here, thread-safe); GNU OpenMP
is not fork-safe, so start worker processes with "spawn"/"forkserver" after using them.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from driftloc.cellmap import Chain
from driftloc.hmm.emission import Emission
from driftloc.hmm.inputs import (
    check_end,
    check_level,
    check_observations,
    check_start,
    check_threads,
    impossible,
    unreachable_end,
)
from driftloc.hmm.kernels.viterbi import backtrack, path_score, viterbi_parallel, viterbi_serial
from driftloc.hmm.posterior import PosteriorMethod, checkpointed, fused, use_fused
from driftloc.hmm.results import Posterior, ViterbiResult
from driftloc.hmm.structures import CompassHMM, as_hmm, log_records, stack

#: default refusal threshold for dense marginals: (T + 1) * N float32 entries
MAX_DENSE_ENTRIES = 50_000_000
#: below this many transition entries per step the serial kernels are used: a parallel region
#: costs microseconds on an idle machine and a scheduler time slice when cores are contended
PARALLEL_MIN_ENTRIES = 400_000
#: Viterbi block length (steps per barrier) and wavefront chunk (cells)
BLOCK_STEPS = 8
CHUNK_CELLS = 1024


def _thread_parts(threads: int | None, entries: int) -> int:
    """Number of parallel parts: ``threads`` if given, else numba's thread count for large
    problems and 1 for small ones."""
    if check_threads(threads) is not None:
        return int(threads)
    return 1 if entries < PARALLEL_MIN_ENTRIES else max(1, numba.get_num_threads())


def _block_steps(n: int, halo: int, parts: int, n_steps: int) -> int:
    """Steps per block: :data:`BLOCK_STEPS`, fewer when the trapezoid overlaps (about
    ``K * halo`` cells per part boundary) would exceed ~10 % of a part."""
    k = BLOCK_STEPS
    if parts > 1 and halo > 0:
        k = min(k, max(1, int(0.1 * (n / parts) / halo)))
    return max(1, min(k, n_steps))


# ----------------------------------------------------------------------------------------------
# Viterbi
# ----------------------------------------------------------------------------------------------


def _slot_dtype(max_indegree: int) -> type[np.unsignedinteger[Any]]:
    if max_indegree <= 255:
        return np.uint8
    if max_indegree <= 65535:
        return np.uint16
    return np.uint32


def viterbi(
    model: CompassHMM | Chain,
    observations: ArrayLike,
    start_prob: ArrayLike,
    *,
    end_log: ArrayLike | None = None,
    start_record: int = 0,
    emission: Emission | None = None,
    threads: int | None = None,
    block_steps: int | None = None,
) -> ViterbiResult:
    """Most likely cell sequence for a compass log.

    Args:
        model: a :class:`CompassHMM` (reused structures) or a :class:`Chain` (wrapped with
            ``emission``, default :class:`Emission`).
        observations: ``(T,)`` symbol indices 0..8.
        start_prob: ``(N,)`` initial distribution (normalised here).
        end_log: optional ``(N,)`` log-weights of the final cell (0 = no penalty, -inf =
            forbidden), e.g. from :func:`~driftloc.hmm.end_log_weights`.
        start_record: chain record of the first interval (time-varying chains).
        threads: parallel parts (default: numba's thread count when the chain has at least
            :data:`PARALLEL_MIN_ENTRIES` entries, else 1).
        block_steps: steps per block K (default :func:`_block_steps`); a tuning knob, the result
            does not depend on it.

    Memory: ``T * N`` bytes of back-pointers (uint8 slots; 2 or 4 bytes when a cell has more
    than 255 / 65535 predecessors), ``(K + 1) * N`` float64 scores and the chain's structure.

    Returns:
        :class:`ViterbiResult` ``(path, log_probability)``; ties go to the lowest slot (lowest
        source id). The path is optimal for log P rounded to float32 (at most ~1e-7 relative per
        step from the exact optimum); the returned log-probability is that of the path, exactly
        in float64.

    Raises:
        ImpossibleLogError: no path has positive probability; ``step`` is the first reading
            after which no cell remains possible (``T - 1`` when only the end fix is to blame).
    """
    hmm = as_hmm(model, emission)
    obs = check_observations(observations, hmm.logQt.shape[0])
    pi = check_start(start_prob, hmm.n)
    end = check_end(end_log, hmm.n)
    used, step_block = log_records(hmm, obs.size, start_record)
    preds = [hmm.predecessors(r) for r in used]
    ptr, (code, logp) = stack(preds, ("code", "logp"))
    max_in = max(pr.max_indegree for pr in preds)
    halo = max(pr.halo for pr in preds)
    parts = _thread_parts(threads, int(code.size // len(preds)))
    K = _block_steps(hmm.n, halo, parts, int(obs.size)) if block_steps is None else block_steps
    if K < 1:
        raise ValueError(f"block_steps must be >= 1, got {block_steps}")
    back = np.empty((obs.size, hmm.n), dtype=_slot_dtype(max_in))
    buf = np.empty((K + 1, hmm.n), dtype=np.float64)
    with np.errstate(divide="ignore"):
        buf[0] = np.log(pi)
    logqt = hmm.logQt
    alive = np.zeros((parts, obs.size), dtype=np.int64)
    kernel = viterbi_parallel if parts > 1 else viterbi_serial
    dead = kernel(buf, obs, step_block, ptr, code, logp, logqt, back, halo, K, parts, CHUNK_CELLS, alive)
    if dead >= 0:
        raise impossible(obs, int(dead))
    final = buf[obs.size % (K + 1)]
    if end is not None:
        final = final + end
    last = int(np.argmax(final))
    if not np.isfinite(final[last]):
        raise unreachable_end(int(obs.size))
    path = backtrack(last, back, step_block, ptr, code)
    del back
    exact = _path_log_probability(hmm, obs, pi, path, end, start_record)
    return ViterbiResult(path=path, log_probability=exact)


def path_log_probability(
    model: CompassHMM | Chain,
    observations: ArrayLike,
    start_prob: ArrayLike,
    path: ArrayLike,
    *,
    end_log: ArrayLike | None = None,
    start_record: int = 0,
    emission: Emission | None = None,
) -> float:
    """Joint log-probability (float64) of one ``(T + 1,)`` path and the readings, ``-inf`` if
    impossible: the quantity :func:`viterbi` maximises."""
    hmm = as_hmm(model, emission)
    obs = check_observations(observations, hmm.logQt.shape[0])
    pi = check_start(start_prob, hmm.n)
    x = np.asarray(path, dtype=np.int64)
    if x.shape != (obs.size + 1,):
        raise ValueError(f"path must have T + 1 = {obs.size + 1} cells, got shape {x.shape}")
    if x.min() < 0 or x.max() >= hmm.n:
        raise ValueError(f"path cells must be in [0, {hmm.n})")
    return _path_log_probability(hmm, obs, pi, x, check_end(end_log, hmm.n), start_record)


def _path_log_probability(
    hmm: CompassHMM,
    obs: NDArray[np.int8],
    pi: NDArray[np.float64],
    x: NDArray[np.int64],
    end: NDArray[np.float64] | None,
    start_record: int,
) -> float:
    recs = hmm.step_records(obs.size, start_record)
    src, dst = x[:-1], x[1:]
    pij = np.zeros(obs.size, dtype=np.float64)
    sym = np.zeros(obs.size, dtype=np.int16)  # heading symbols reach 241
    for r in np.unique(recs):
        sel = np.flatnonzero(recs == r)
        pij[sel] = np.asarray(hmm.chain.P[int(r)][src[sel], dst[sel]]).ravel()
        sym[sel] = hmm.emission.edge_symbols(hmm.chain, int(r), src[sel], dst[sel])
    return _sum_path_terms(hmm, obs, pi, x, pij, sym, end)


def _sum_path_terms(
    hmm: CompassHMM,
    obs: NDArray[np.int8],
    pi: NDArray[np.float64],
    x: NDArray[np.int64],
    pij: NDArray[np.float64],
    sym: NDArray[np.integer],
    end: NDArray[np.float64] | None,
) -> float:
    """Joint log-probability of path ``x`` from its per-step ``P[x_t, x_{t+1}]`` and true
    symbols (a symbol is irrelevant where ``pij`` is 0)."""
    last = 0.0 if end is None else float(end[x[-1]])
    return float(path_score(float(pi[x[0]]), pij, np.asarray(sym, dtype=np.int64), obs, hmm.logQ, last))


def forward_backward(
    model: CompassHMM | Chain,
    observations: ArrayLike,
    start_prob: ArrayLike,
    *,
    end_log: ArrayLike | None = None,
    start_record: int = 0,
    path: ArrayLike | None = None,
    level: float = 0.9,
    marginals: bool = False,
    max_dense: int = MAX_DENSE_ENTRIES,
    emission: Emission | None = None,
    threads: int | None = None,
    method: PosteriorMethod | str = "auto",
) -> Posterior:
    """Posterior marginals of the cell at every step (scaled forward-backward).

    Args:
        model, observations, start_prob, end_log, start_record, emission: as :func:`viterbi`.
        threads: checked as by :func:`viterbi`; the forward-backward kernels run on the
            calling thread.
        path: optional ``(T + 1,)`` cells whose marginal is reported per step (the Viterbi path).
        level: credible-region probability (0.9 = smallest set holding >= 90 %).
        marginals: also return the dense ``(T + 1, N)`` float32 marginals; refused (ValueError)
            above ``max_dense`` entries, use the summaries instead.
        method: ``"fused"``: two sweeps keeping all T + 1 forward vectors (``8 (T + 1) N``
            bytes; :func:`~driftloc.hmm.posterior.fused`); ``"checkpointed"``: forward vectors
            kept every ``~sqrt(T)`` steps and recomputed per block (``O(sqrt(T) N)`` memory,
            the forward sweep twice); ``"auto"`` (default): fused up to
            :data:`~driftloc.hmm.posterior.FUSED_MAX_ENTRIES` entries ``(T + 1) N``, else
            checkpointed. The same results either way, bit for bit.

    Each marginal sums to 1.

    Raises:
        ImpossibleLogError: as :func:`viterbi`.
    """
    hmm = as_hmm(model, emission)
    obs = check_observations(observations, hmm.logQt.shape[0])
    pi = check_start(start_prob, hmm.n)
    end = check_end(end_log, hmm.n)
    level = check_level(level)
    n, T = hmm.n, int(obs.size)
    p_arr = None if path is None else np.ascontiguousarray(path, dtype=np.int64)
    if p_arr is not None and p_arr.shape != (T + 1,):
        raise ValueError(f"path must have T + 1 = {T + 1} cells, got shape {p_arr.shape}")
    if marginals and (T + 1) * n > max_dense:
        raise ValueError(
            f"dense marginals would hold {(T + 1) * n:,} values (> {max_dense:,}); "
            "use the per-step summaries (marginals=False)"
        )
    used, step_block = log_records(hmm, T, start_record)
    check_threads(threads)  # the forward-backward kernels are single-thread
    if use_fused(method, n, T):
        return fused(
            hmm, obs, pi, end, used, step_block, do_viterbi=False, path=p_arr, level=level, marginals=marginals
        )[1]
    return checkpointed(hmm, obs, pi, end, used, step_block, p_arr, level, marginals)
